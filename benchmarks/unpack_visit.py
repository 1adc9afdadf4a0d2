"""Brings a device visit's archives (benchmarks/gpu_paper.sh, gpu_detach.sh: `<item>.tgz`, `snapshot.tgz`) into
the checkout, so that an unfinished search is kept in git and continues from any clone:

    python benchmarks/unpack_visit.py DIR_OR_TGZ... [--overwrite]

Each result folder in an archive (`results/paper_budget/<stage>`, `results/beyond/<name>`) replaces the
checkout's copy where it continues it (the checkout's history.csv is a prefix of the archive's); a folder that
would lose rows is refused unless `--overwrite`. Checkpoints: only the newest is kept (a resume needs no more),
none where the stage is done (stage.json "status": "done"), and orbax's commit_success.txt files are dropped:
they hold the machine's absolute path, and a local resume does not read them (tested by hand, 2026-12-22:
`neuromech run w_3ms_stage1 --resume` from such a copy). Logs and other paths are left out. Later archives
win over earlier ones: pass them in the order they came back.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("results/paper_budget", "results/beyond")


def folders(tree: Path) -> list[Path]:
    """The result folders (holding config.resolved.json) of an extracted archive, relative to it."""
    return sorted(p.parent.relative_to(tree) for p in tree.glob("results/*/*/config.resolved.json")
                  if str(p.parent.relative_to(tree).parent) in KINDS)


def continues(old: Path, new: Path) -> bool:
    """Whether the new folder's history.csv extends the old one's (or the old one has none)."""
    h_old, h_new = old / "history.csv", new / "history.csv"
    if not h_old.exists():
        return True
    return h_new.exists() and h_new.read_text().startswith(h_old.read_text())


def trim(folder: Path) -> None:
    ck = folder / "checkpoints"
    if not ck.is_dir():
        return
    stage = folder / "stage.json"
    done = stage.exists() and json.loads(stage.read_text()).get("status") == "done"
    steps = sorted((int(p.name), p) for p in ck.iterdir() if p.is_dir() and p.name.isdigit())
    for _, p in (steps if done else steps[:-1]):
        shutil.rmtree(p)
    for p in ck.iterdir():
        if not (p.is_dir() and p.name.isdigit()):  # orbax temporaries of a save cut by the snapshot
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    for p in ck.rglob("commit_success.txt"):
        p.unlink()
    if done:
        ck.rmdir()


def main(argv: list[str] | None = None, root: Path = ROOT) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", type=Path, help="archives, or folders holding them (files_at)")
    ap.add_argument("--overwrite", action="store_true", help="replace a folder even where it loses history rows")
    a = ap.parse_args(argv)
    archives = [t for p in a.paths for t in (sorted(p.glob("*.tgz")) if p.is_dir() else [p])]
    status = 0
    for arc in archives:
        with tempfile.TemporaryDirectory() as tmp, tarfile.open(arc) as tf:
            tf.extractall(tmp, filter="data")
            for rel in folders(Path(tmp)):
                new, old = Path(tmp) / rel, root / rel
                if old.exists() and not continues(old, new) and not a.overwrite:
                    print(f"{arc.name}: {rel} would lose history rows of the checkout's copy; left as it is "
                          "(--overwrite replaces it)", file=sys.stderr)
                    status = 1
                    continue
                trim(new)
                shutil.rmtree(old, ignore_errors=True)
                shutil.copytree(new, old)
                print(f"{arc.name}: {rel}")
    return status


if __name__ == "__main__":
    sys.exit(main())
