"""Result folders: every file of one (`results`), its provenance, its pinned inputs, and the tables read from them."""
