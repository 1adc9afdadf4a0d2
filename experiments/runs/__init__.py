"""Running the plant for a config or a stored result: a search end to end, its adapter, replay, recording, final policies."""
