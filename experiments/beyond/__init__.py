"""Beyond the paper: the human-gait study and the export of a result to the field's formats."""
