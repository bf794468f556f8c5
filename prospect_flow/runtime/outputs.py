"""The one rule for every file a command writes.

- An output that is the same file as an input of the command (a hard link, a symlink, a bind mount
  of it) is refused.
- An existing output needs `force`; then the name is replaced by a new file: a symlink there is
  never followed and a hard link never written through, so what they point to is untouched.
- Derived outputs (views, recovered and reprocessed recordings, configs) are written to a temporary
  file beside the target and renamed into place only when complete (`atomic_output`); on failure
  nothing is left at the output path. Live recordings are written under their final name, so a
  killed recorder leaves a readable partial file (`live_output` only checks and clears the name).
- An OSError writing an output is one line naming the path: "cannot write out.rrd: No space left on device".
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from prospect_flow.errors import ConfigError, ProspectError

PathLike = str | os.PathLike

# what only a write raises when it names no file (a read of an input raises none of these)
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether `a` and `b` are one file (same device and inode, symlinks followed); False if either is missing."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def write_error(path: PathLike, e: OSError) -> ProspectError:
    """The one-line error for an OSError writing `path`."""
    return ProspectError(f"cannot write {path}: {e.strerror or e}")


def check_output(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False) -> Path:
    """Refuse `path` as an output when it is one of `inputs`, a directory, or exists without `force`."""
    path = _valid(path)
    for source in inputs:
        if source is not None and same_file(source, path):
            raise ConfigError(f"{path} is the same file as the input {source}; give a different output path")
    if path.is_dir() and not path.is_symlink():
        raise ConfigError(f"{path} is a directory; give a file name")
    if os.path.lexists(path) and not force:
        raise ConfigError(f"{path} exists; pass --force to overwrite it")
    return path


def live_output(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False) -> Path:
    """Check a live recording's path by the rule and clear the name (with `force`) so its writer creates a new file
    there instead of following a symlink or truncating a hard link. The recording is written under this name."""
    return live_outputs([path], inputs=inputs, force=force)[0]


def live_outputs(paths: Iterable[PathLike], *, inputs: Iterable[PathLike | None] = (), force: bool = False
                 ) -> list[Path]:
    """`live_output` for several names: every one is checked before any is cleared."""
    inputs = list(inputs)
    checked = [check_output(p, inputs=inputs, force=force) for p in paths]
    for path in checked:
        if os.path.lexists(path):
            try:
                path.unlink()
            except OSError as e:
                raise write_error(path, e) from e
    return checked


@contextlib.contextmanager
def atomic_output(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False,
                  private: bool = False) -> Iterator[Path]:
    """`with atomic_output(out, inputs=[src], force=f) as tmp:` write `tmp`; it becomes `out` when the block ends.

    `tmp` is a new file beside `out` (same filesystem), mode FILE_MODE minus the umask (never
    world-writable) or 0600 with `private`. On any exception it is removed and `out` is left as it was;
    an OSError becomes one line naming `out`."""
    path = check_output(path, inputs=inputs, force=force)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise write_error(path, e) from e
    os.close(fd)
    tmp = Path(name)
    try:
        if not private:
            # the recording package imports this module; its writer holds the mode rule
            from prospect_flow.runtime.recording.writer import create_private

            create_private(tmp).close()  # mkstemp made it 0600
        yield tmp
        os.replace(tmp, path)  # replaces a symlink at `path`, never what it points to
    except OSError as e:
        _remove(tmp)
        if e.filename in (None, name) and (e.filename is not None or e.errno in _WRITE_ERRNOS):
            raise write_error(path, e) from e
        raise
    except BaseException:
        _remove(tmp)
        raise


def write_atomic(path: PathLike, data: bytes, *, inputs: Iterable[PathLike | None] = (), force: bool = False) -> Path:
    """Write `data` to `path` by the rule of `atomic_output`."""
    with atomic_output(path, inputs=inputs, force=force) as tmp, tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())  # a full disk or a quota shows here, before the rename
    return Path(path)


@contextlib.contextmanager
def output_directory(path: PathLike) -> Iterator[Path]:
    """Create the directory `path` (and missing parents) for a command's outputs; if the block fails, remove
    the directories created here that are still empty. An OSError is one line naming the directory."""
    path = Path(path)
    created = make_directory(path)
    try:
        yield path
    except BaseException:
        _remove_empty(created)
        raise


def make_directory(path: PathLike) -> list[Path]:
    """mkdir -p `path`; the directories it created, deepest last. An OSError is one line."""
    path = _valid(path)
    missing = [p for p in (path, *path.parents) if not os.path.lexists(p)][::-1]
    try:
        for p in missing:
            p.mkdir()
        if not path.is_dir():
            raise ConfigError(f"{path} exists and is not a directory; give a directory for the outputs")
    except OSError as e:
        _remove_empty([p for p in missing if p.is_dir()])
        raise ProspectError(f"cannot create directory {path}: {e.strerror or e}") from e
    return missing


@contextlib.contextmanager
def staged_directory(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False
                     ) -> Iterator[Path]:
    """A set of outputs written into a new directory beside `path`, which becomes `path` when the block ends
    (or, when `path` exists and `force` is given, whose files replace theirs in it). An existing, non-empty
    `path` needs `force`; a failure leaves nothing behind (and removes the parents created for it)."""
    path, inputs = _valid(path), [p for p in inputs if p is not None]
    if os.path.lexists(path) and not path.is_dir():
        raise ConfigError(f"{path} exists and is not a directory; give a directory for the outputs")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise ConfigError(f"{path} exists and is not empty; pass --force to write into it")
    with output_directory(path.parent):
        stage = _new_directory(path)
        try:
            yield stage
            _publish(stage, path, inputs=inputs, force=force)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def _new_directory(path: Path) -> Path:
    """A new, hidden directory beside `path`, made as `mkdir` makes one (0777 minus the umask; mkdtemp's is 0700)."""
    while True:
        stage = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            stage.mkdir()
            return stage
        except FileExistsError:
            continue
        except OSError as e:
            raise ProspectError(f"cannot create directory {path}: {e.strerror or e}") from e


def _publish(stage: Path, path: Path, *, inputs: list[PathLike], force: bool) -> None:
    if not os.path.lexists(path):
        try:
            os.rename(stage, path)  # fails if another process made `path` meanwhile: then merge
            return
        except OSError:
            pass
    moves = [(f, path / f.relative_to(stage)) for f in sorted(stage.rglob("*")) if not f.is_dir()]
    for _, target in moves:
        check_output(target, inputs=inputs, force=force)
    for source, target in moves:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, target)
        except OSError as e:
            raise write_error(target, e) from e


def _valid(path: PathLike) -> Path:
    if "\0" in os.fspath(path):
        raise ConfigError(f"{os.fspath(path)!r} is not a valid path: it holds a NUL byte")
    return Path(path)


def _remove(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


def _remove_empty(directories: list[Path]) -> None:
    for d in reversed(directories):
        with contextlib.suppress(OSError):
            d.rmdir()
