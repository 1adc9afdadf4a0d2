"""benchmarks/unpack_visit.py: a returned search continues the checkout's copy, keeps one checkpoint, and
brings no path of the machine it ran on; a copy that would lose history is refused."""
import importlib.util
import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("unpack_visit", ROOT / "benchmarks" / "unpack_visit.py")
unpack_visit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(unpack_visit)


def _folder(base: Path, rel: str, rows: int, steps=(), done=False) -> None:
    d = base / rel
    d.mkdir(parents=True)
    (d / "config.resolved.json").write_text("{}")
    (d / "history.csv").write_text("generation\n" + "".join(f"{g}\n" for g in range(rows)))
    if done:
        (d / "stage.json").write_text('{"status": "done"}')
    for g in steps:
        (d / "checkpoints" / str(g) / "state").mkdir(parents=True)
        (d / "checkpoints" / str(g) / "commit_success.txt").write_text(f"written to /tmp/visit/repo/{rel}")
        (d / "checkpoints" / str(g) / "state" / "data").write_text("x")
    if steps:
        (d / "checkpoints" / f"{steps[-1] + 5}.orbax-checkpoint-tmp-1").mkdir()


def _archive(tmp: Path, name: str, folders) -> Path:
    src = tmp / f"src_{name}"
    for args in folders:
        _folder(src, *args)
    arc = tmp / f"{name}.tgz"
    with tarfile.open(arc, "w:gz") as tf:
        tf.add(src / "results", arcname="results")
    return arc


def test_a_returned_search_continues_the_checkout_with_its_newest_checkpoint_only(tmp_path):
    repo = tmp_path / "repo"
    _folder(repo, "results/beyond/x_gpu", 3)
    arc = _archive(tmp_path, "a", [("results/beyond/x_gpu", 8, (50, 55, 58)),
                                   ("results/paper_budget/staging", 4, (90, 95), True)])
    assert unpack_visit.main([str(arc)], root=repo) == 0
    ck = repo / "results/beyond/x_gpu/checkpoints"
    assert sorted(p.name for p in ck.iterdir()) == ["58"]  # no older step, no orbax temporary
    assert not list(ck.rglob("commit_success.txt"))  # they hold the machine's absolute path
    assert (repo / "results/beyond/x_gpu/history.csv").read_text().count("\n") == 9
    assert not (repo / "results/paper_budget/staging/checkpoints").exists()  # a done stage needs none


def test_a_returned_copy_that_would_lose_history_rows_is_refused_unless_asked(tmp_path):
    repo = tmp_path / "repo"
    _folder(repo, "results/beyond/x_gpu", 10)
    arc = _archive(tmp_path, "b", [("results/beyond/x_gpu", 4, (20,))])
    assert unpack_visit.main([str(arc)], root=repo) == 1
    assert (repo / "results/beyond/x_gpu/history.csv").read_text().count("\n") == 11  # left as it was
    assert unpack_visit.main([str(arc), "--overwrite"], root=repo) == 0
    assert (repo / "results/beyond/x_gpu/history.csv").read_text().count("\n") == 5
