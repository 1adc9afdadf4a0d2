"""The fused kernel runs where JAX runs (CPU here, the GPU when JAX's default backend is one), and a result
records the device its step ran on."""
import pytest

from envs import fused
from experiments.store import provenance


def test_the_kernel_follows_jax_to_the_cpu(monkeypatch):
    monkeypatch.delenv("NEUROMECH_FUSED_TARGET", raising=False)
    assert fused.target() == "cpu"  # JAX_PLATFORMS=cpu in the suite


def test_the_target_can_be_named_and_a_wrong_one_is_refused(monkeypatch):
    monkeypatch.setenv("NEUROMECH_FUSED_TARGET", "GPU")
    assert fused.target() == "gpu"
    monkeypatch.setenv("NEUROMECH_FUSED_TARGET", "tpu")
    with pytest.raises(ValueError, match="allowed cpu or gpu"):
        fused.target()


def test_a_fused_result_records_the_kernels_device(monkeypatch):
    monkeypatch.delenv("NEUROMECH_FUSED_TARGET", raising=False)
    d = provenance.fused_device_info()
    assert d["platform"] == "cpu" and d["isa"] == "native" and d["kind"] == provenance.cpu_model()
