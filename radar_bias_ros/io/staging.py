"""Output directories that appear whole or not at all.

Every writer of a bag directory (simulate, import-asterix, estimate --out, record) builds it
in a temporary sibling directory created here (`.<name>.partial-XXXXXX`, same file system) and
renames it into place only once it is complete. A command that fails part-way leaves nothing
behind (and nothing half-written at the path the user named); an existing directory is replaced
only when the caller says overwrite, and only when it holds nothing but files of the kinds the
writer itself makes (a bag's metadata.yaml and *.mcap, ...): never a path the user did not ask
to replace, never a directory of other files, never through a symbolic link.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable


class OutputError(ValueError):
    """The output path cannot be written (exists, is not ours to replace, ...): one line."""


def _ours(path: Path, owned: Callable[[str], bool]) -> list[str]:
    """Names in directory `path` that the writer does not make (empty: safe to replace)."""
    return sorted(p.name for p in path.iterdir() if not (p.is_file() and not p.is_symlink() and owned(p.name)))


def _umask() -> int:
    """The process's umask (read from /proc: setting it to read it back would race other threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


def absolute(path: str | Path) -> Path:
    """path as the system will find it, made absolute: its parent resolved (symbolic links
    followed, then `..` as the kernel takes it: `link/../x` is beside the link's target, as
    cli.check_outputs resolves it), its last component kept as written (a link there is refused,
    never followed). `.`, `..` and `x/..` name a directory itself: resolved whole (`.` has no
    name, and its parent is itself: a sibling of it could not be made)."""
    p = Path(path)  # "x/./", "x/" -> "x"; "." -> ""
    try:
        if p.name in ("", ".."):
            return Path(os.path.realpath(p))
        return Path(os.path.realpath(p.parent)) / p.name
    except FileNotFoundError:  # os.getcwd(): the working directory was removed
        raise OutputError(f"{path}: the working directory no longer exists; give an absolute path") from None


def _is_cwd(path: Path) -> bool:
    try:
        return os.path.samefile(path, os.getcwd())
    except OSError:  # no working directory any more (removed under us)
        return False


class StagedDirectory:
    """A directory built at `path` (a temporary sibling) and moved to `target` by commit().

    overwrite: replace an existing `target` that holds only files `owned` accepts; an empty
    existing directory is always taken. Raises OutputError at once when `target` cannot be
    written, so nothing is computed for an output that would be refused at the end.
    """

    def __init__(self, target: str | Path, *, overwrite: bool = False,
                 owned: Callable[[str], bool] = lambda name: False, what: str = "output") -> None:
        self.named = Path(target)  # as the user wrote it, for messages
        self.target = absolute(target)
        self.overwrite = overwrite
        self.owned = owned
        self.what = what
        self._check_target()
        parent = self.target.parent
        self._made_parents = [p for p in [parent, *parent.parents] if not p.exists()]
        parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.partial-", dir=parent))
        self.done = False

    def _check_target(self) -> None:
        t, named = self.target, self.named
        if t.is_symlink():
            raise OutputError(f"{named}: is a symbolic link; not writing the {self.what} through it")
        if not t.exists():
            return
        if t.is_dir() and _is_cwd(t):  # replacing it would orphan the shell's directory
            raise OutputError(f"{named}: is the working directory; name a new directory for the {self.what} "
                              f"(e.g. {os.path.join(str(named), self.what)})")
        if not t.is_dir():
            raise OutputError(f"{named}: exists and is not a directory; choose another output")
        contents = list(t.iterdir())
        if not contents:
            return
        if not self.overwrite:
            raise OutputError(f"{named}: already exists (choose another output or overwrite)")
        foreign = _ours(t, self.owned)
        if foreign:
            raise OutputError(f"{named}: not a {self.what} directory (holds {foreign[0]}); not overwriting")

    @property
    def replaces(self) -> bool:
        """Whether commit() would replace an existing directory that holds something (an old bag)."""
        t = self.target
        return t.is_dir() and not t.is_symlink() and any(t.iterdir())

    def commit(self) -> Path:
        """Move the finished directory to `target` (replacing the old one as allowed); returns target."""
        if self.done:
            return self.target
        self._check_target()  # again: the target may have changed while we wrote
        os.chmod(self.path, 0o777 & ~_umask())  # mkdtemp's 0700 was for the partial only
        old = None
        if self.target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.old-", dir=self.target.parent))
            os.replace(self.target, old)  # an (empty) directory is replaced by the renamed one
        try:
            os.replace(self.path, self.target)
        except OSError:
            if old is not None:
                os.replace(old, self.target)
            raise
        self.done = True
        if old is not None:  # checked just above: only files the writer makes
            for p in old.iterdir():
                p.unlink()
            old.rmdir()
        return self.target

    def abort(self) -> None:
        """Remove the temporary directory (ours, all of it) and the parents we created; the
        target is left as it was."""
        if self.done:
            return
        self.done = True
        shutil.rmtree(self.path, ignore_errors=True)
        for p in self._made_parents:  # deepest first; only while empty
            try:
                p.rmdir()
            except OSError:
                break

    def __enter__(self) -> "StagedDirectory":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
