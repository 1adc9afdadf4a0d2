"""Shared fixtures. A persistent compilation cache makes repeated runs of the suite cheaper; the
first run in a clean clone (CI) compiles everything once."""
import os
import pathlib

import jax
import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture(scope="session")
def key():
    return jax.random.key(0)
