"""The paper as one pipeline: `neuromech reproduce` runs the stages of `pipeline.toml` and writes docs/REPRODUCTION.md."""
