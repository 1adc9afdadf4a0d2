"""Search configs: the schema (`config`, its `sections`, the `ensemble` of [robust]) beside one TOML file per search."""
