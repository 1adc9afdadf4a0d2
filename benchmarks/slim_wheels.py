"""Rewrites the carried mujoco and mujoco-mjx wheels in a wheel folder without what an off-screen run
never imports: mujoco's `experimental/studio` (14 MB of the 27 MB wheel) and mjx's `test_data` (6.5 of
7.3 MB). The originals move to `--keep`. The device copies the working tree plus carried paths under a
size limit, and the full wheels alone take most of it.

    python benchmarks/slim_wheels.py --wheels .whl --keep ../whl_full
"""
import argparse
import shutil
import zipfile
from pathlib import Path

DROP = {"mujoco-": ("mujoco/experimental/studio/",), "mujoco_mjx-": ("mujoco/mjx/test_data/",)}


def slim(wheel: Path, prefixes: tuple[str, ...], keep: Path) -> None:
    original = keep / wheel.name
    shutil.move(wheel, original)
    with zipfile.ZipFile(original) as src, zipfile.ZipFile(wheel, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename.startswith(prefixes):
                continue
            data = src.read(info.filename)
            if info.filename.endswith(".dist-info/RECORD"):  # keep RECORD true to the files installed
                data = b"\n".join(ln for ln in data.split(b"\n") if not ln.decode().startswith(prefixes))
            dst.writestr(info, data)
    print(f"{wheel.name}: {original.stat().st_size / 1e6:.1f} -> {wheel.stat().st_size / 1e6:.1f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wheels", type=Path, default=Path(".whl"))
    ap.add_argument("--keep", type=Path, required=True, help="folder for the original wheels")
    args = ap.parse_args()
    args.keep.mkdir(parents=True, exist_ok=True)
    for wheel in sorted(args.wheels.glob("*.whl")):
        prefixes = next((p for k, p in DROP.items() if wheel.name.startswith(k)), None)
        if prefixes is None:
            continue
        with zipfile.ZipFile(wheel) as z:
            if not any(n.startswith(prefixes) for n in z.namelist()):
                print(f"{wheel.name}: already slim")
                continue
        slim(wheel, prefixes, args.keep)


if __name__ == "__main__":
    main()
