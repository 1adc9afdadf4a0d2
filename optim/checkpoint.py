"""Checkpoints of a search (orbax) and atomic result files.

A checkpoint at step g holds the state after g completed generations: the evosax states, the
best-so-far (z, J, branch, measures), the run key (checked against the seed on restore), and a JSON
part (`meta`: the history rows, elapsed wall time, anything the caller adds). Resuming from step g
runs generation g next with key fold_in(k_run, g), so a killed and resumed search ends
bit-identical to one never killed.
"""
from __future__ import annotations

import json
import os
import signal
import tempfile
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class Mismatch(ValueError):
    """A readable checkpoint that belongs to another search (another seed, another state layout)."""


def _manager(directory: Path, keep: int) -> ocp.CheckpointManager:
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
    return ocp.CheckpointManager(Path(directory).absolute(), options=opts)


def save(directory: Path, step: int, state: Any, key, meta: dict, keep: int = 3) -> None:
    """Write checkpoint `step` (completed generations) and wait until it is on disk.

    state: a `SearchState` (any pytree of arrays); key: the run key; meta: JSON-serialisable dict.
    Orbax writes into a temporary folder and renames it when complete, so a kill mid-save leaves
    the previous checkpoint as the latest.
    """
    with _manager(directory, keep) as mngr:
        mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave({"search": state, "key": key}),
                                                meta=ocp.args.JsonSave(meta)), force=True)
        mngr.wait_until_finished()


def latest_step(directory: Path) -> int | None:
    """The newest complete checkpoint step in `directory`, or None."""
    if not Path(directory).is_dir():
        return None
    with _manager(directory, 1) as mngr:
        return mngr.latest_step()


def all_steps(directory: Path) -> list[int]:
    """Every complete checkpoint step in `directory`, oldest first ([] for none)."""
    if not Path(directory).is_dir():
        return []
    with _manager(directory, 1) as mngr:
        return sorted(mngr.all_steps())


DAMAGED = ".damaged"  # suffix of a checkpoint folder set aside (orbax reads only whole-number names)


class _quiet_orbax:
    """Hold back orbax's own ERROR lines (raw metadata dumps) while a possibly damaged checkpoint is tried:
    the caller says in one line what was damaged and what it did."""

    def __enter__(self):
        import logging
        self.loggers = [logging.getLogger(n) for n in ("absl", "orbax")]
        self.levels = [lg.level for lg in self.loggers]
        for lg in self.loggers:
            lg.setLevel(logging.CRITICAL)
        return self

    def __exit__(self, *exc):
        for lg, lv in zip(self.loggers, self.levels):
            lg.setLevel(lv)
        return False


def set_aside(directory: Path, step: int) -> Path:
    """Rename checkpoint `step` to `<step>.damaged` (`.damaged2`, ... if taken): kept for a look, no longer
    a step, so the next save of that step does not collide with it. Returns the new path."""
    src = Path(directory) / str(step)
    dst, n = src.with_name(f"{step}{DAMAGED}"), 1
    while dst.exists():
        n += 1
        dst = src.with_name(f"{step}{DAMAGED}{n}")
    os.replace(src, dst)
    return dst


def restore_good(directory: Path, template: Any, key, log=None) -> tuple[int, Any, dict]:
    """`restore` of the newest checkpoint that can be read. A damaged one (truncated, unreadable) newer
    than it is set aside (`set_aside`: renamed `<step>.damaged`, kept) and named through `log`, so the run
    goes on from the readable one and saves its steps again. `Mismatch` (another seed or layout) is raised
    as it is; ValueError naming every damaged checkpoint when none can be read (nothing is renamed then)."""
    damaged = []
    for step in reversed(all_steps(directory)):
        try:
            with _quiet_orbax():
                got = restore(directory, template, key, step)
        except Mismatch:
            raise
        except Exception as e:  # orbax, tensorstore and json raise many kinds for a damaged folder
            damaged.append((step, f"{type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"))
            continue
        for bad, why in damaged:
            kept = set_aside(directory, bad)
            if log is not None:
                log(f"checkpoint {Path(directory) / str(bad)} is damaged ({why.split(':')[0]}); kept as {kept.name}, "
                    f"resuming from generation {step}")
        return got
    if damaged:
        raise ValueError(f"no readable checkpoint in {directory}: " + "; ".join(f"{b} ({w})" for b, w in damaged)
                         + "; start again with --overwrite, or in another --out")
    raise ValueError(f"no checkpoint in {directory}")


def restore(directory: Path, template: Any, key, step: int | None = None) -> tuple[int, Any, dict]:
    """(step, state, meta) from `directory` (latest step unless given).

    template: a state of the same structure (e.g. `Search.init()`), used for shapes and dtypes;
    key: the run key the caller expects; ValueError if the checkpoint was written with another one
    (another seed) or none exists.
    """
    step = latest_step(directory) if step is None else step
    if step is None:
        raise ValueError(f"no checkpoint in {directory}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, {"search": template, "key": key})
    with _manager(directory, 1) as mngr:
        try:
            got = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                             meta=ocp.args.JsonRestore()))
            state, meta = got.state, got.meta
        except (ValueError, KeyError, TypeError) as e:
            # a checkpoint of an older layout (e.g. written before a field was added to Measures)
            raw = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                             meta=ocp.args.JsonRestore()))
            state, meta = migrate(raw.state, {"search": template, "key": key}, f"{directory}/{step}", e), raw.meta
    k_saved = np.asarray(jax.random.key_data(state["key"]))
    if not np.array_equal(k_saved, np.asarray(jax.random.key_data(key))):
        raise Mismatch(f"checkpoint {directory}/{step} was written with another seed (run key differs)")
    return step, state["search"], dict(meta)


def _name(k) -> str:
    for attr in ("name", "key", "idx"):  # GetAttrKey, DictKey, SequenceKey
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def _paths(tree) -> dict[tuple[str, ...], Any]:
    """{(name, ...): leaf} of a pytree; list/tuple positions become their index as a string."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {tuple(_name(k) for k in path): leaf for path, leaf in flat}


def migrate(raw: Any, template: Any, where: str, cause: Exception | None = None) -> Any:
    """`template`'s structure filled from `raw` (the checkpoint's tree without a template: nested dicts,
    lists for tuples), matched by field path.

    A leaf the checkpoint lacks is a field added since it was written: only the measures of the stored
    best (`best_m`) may be missing, and they come back as NaN (float) / -1 (int) / False: "not measured"
    (the best's J, branch and parameters are all there; a later better candidate replaces them). Any
    other missing leaf, a leaf the template does not have (a field removed since), or a shape or dtype
    that differs, is a ValueError naming the path.
    """
    have = _paths(raw)
    flat, tdef = jax.tree_util.tree_flatten_with_path(template)
    want = [tuple(_name(k) for k in path) for path, _ in flat]
    refuse = (f"checkpoint {where} does not match this version's search state: {{}} (start the search afresh "
              f"in another --out, or resume with the version that wrote it)"
              + (f"; orbax said: {str(cause)[:200]}" if cause else ""))
    extra = sorted(set(have) - set(want))
    if extra:
        raise Mismatch(refuse.format(f"it holds {', '.join('.'.join(e) for e in extra[:5])}, which this "
                                       f"version does not"))
    leaves, added = [], []
    for names, (_, t) in zip(want, flat):
        label = ".".join(names)
        if names not in have:
            if "best_m" not in names:
                raise Mismatch(refuse.format(f"it has no {label}"))
            t = np.asarray(t)
            fill = np.nan if np.issubdtype(t.dtype, np.floating) else (False if t.dtype == bool else -1)
            leaves.append(jnp.full(t.shape, fill, t.dtype))
            added.append(label)
            continue
        node = have[names]
        if hasattr(t, "dtype") and jax.dtypes.issubdtype(t.dtype, jax.dtypes.prng_key):
            leaves.append(node)
            continue
        a = jnp.asarray(node)
        if a.shape != np.shape(t) or a.dtype != np.asarray(t).dtype:
            raise Mismatch(refuse.format(f"{label} is {a.dtype}{list(a.shape)}, this version has "
                                           f"{np.asarray(t).dtype}{list(np.shape(t))}"))
        leaves.append(a)
    if added:
        warnings.warn(f"checkpoint {where} was written before {', '.join(added)} existed; restored as "
                      f"'not measured' (NaN / -1) for the stored best", stacklevel=3)
    return jax.tree_util.tree_unflatten(tdef, leaves)


# ---------------------------------------------------------------- atomic files
def file_mode() -> int:
    """0666 minus the process umask (what open() would give)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _temp_beside(path: Path, data: str | bytes) -> str:
    """`data` written in full (flushed, fsync'd, ordinary file mode) to a new temporary file beside `path`;
    its name. Nothing is left behind when the write fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())  # mkstemp makes 0600; results are ordinary files
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and os.replace: a reader, or a
    stop at any moment, sees the old file or the new one, never half of one."""
    path = Path(path)
    tmp = _temp_beside(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_together(files: dict[Path, str | bytes]) -> None:
    """Write several files so that a stop by signal leaves all old or all new ones.

    Every file is first written in full to a temporary beside it; then the temporaries replace their
    targets with SIGINT and SIGTERM held back, so a Ctrl-C lands before or after the set, not inside."""
    staged = []
    try:
        for path, data in files.items():
            staged.append((_temp_beside(Path(path), data), Path(path)))
        with _signals_held():
            for tmp, path in staged:
                os.replace(tmp, path)
            staged = []
    finally:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)


class _signals_held:
    """Defer SIGINT/SIGTERM while a few renames run (main thread only; elsewhere a no-op)."""

    def __enter__(self):
        self.got, self.old = [], {}
        try:
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, lambda n, f: self.got.append(n))
        except ValueError:  # not the main thread
            self.old = {}
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        for n in self.got:
            signal.raise_signal(n)
        return False


def write_json(path: Path, obj: Any) -> None:
    """Atomic JSON (indent 2, a trailing newline)."""
    write_atomic(path, json.dumps(obj, indent=2, allow_nan=True) + "\n")


def atomic_via(path: Path, writer) -> None:
    """Atomic write through a function `writer(tmp_path)` that writes a file itself (e.g. wparams.save).

    The temporary file keeps `path`'s suffix, in case the writer checks it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        writer(Path(tmp))
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
