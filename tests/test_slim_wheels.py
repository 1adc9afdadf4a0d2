"""benchmarks/slim_wheels.py: the carried mujoco wheels lose only what an off-screen run never imports."""
import importlib.util
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("slim_wheels", ROOT / "benchmarks" / "slim_wheels.py")
slim_wheels = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slim_wheels)


def _wheel(path: Path, names):
    record = "\n".join(f"{n},sha256=x,1" for n in names)
    with zipfile.ZipFile(path, "w") as z:
        for n in names:
            z.writestr(n, "x")
        z.writestr("mujoco-3.17.0.dist-info/RECORD", record)


def test_studio_leaves_the_wheel_and_its_record_and_the_original_is_kept(tmp_path):
    wheels, keep = tmp_path / "whl", tmp_path / "keep"
    wheels.mkdir(), keep.mkdir()
    w = wheels / "mujoco-3.17.0-cp312-cp312-manylinux_2_28_x86_64.whl"
    _wheel(w, ["mujoco/__init__.py", "mujoco/experimental/studio/big.so", "mujoco/experimental/other.py"])
    slim_wheels.slim(w, slim_wheels.DROP["mujoco-"], keep)
    with zipfile.ZipFile(w) as z:
        names = set(z.namelist())
        record = z.read("mujoco-3.17.0.dist-info/RECORD").decode()
    assert names == {"mujoco/__init__.py", "mujoco/experimental/other.py", "mujoco-3.17.0.dist-info/RECORD"}
    assert "studio" not in record and "mujoco/experimental/other.py" in record
    with zipfile.ZipFile(keep / w.name) as z:
        assert "mujoco/experimental/studio/big.so" in z.namelist()
