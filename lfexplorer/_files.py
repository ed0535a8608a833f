"""Output files: checked to be writable before a long computation, written atomically.

The command line and the reports write through :func:`write_atomically` (a temporary file in
the same folder, then :func:`os.replace`): a failed write leaves no partial file, and an
existing file keeps its old content.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from pathlib import Path


# Output files --------------------------------------------------------------------------------
class OutputError(OSError):
    """An output file that cannot be written (exit code 1, like other failures)."""


def check_output(path: Path | None, option: str) -> None:
    """Fail before a long computation when ``path`` cannot be written.

    Its folder must exist, be a folder and take a new file (tried with a temporary file, so
    read-only file systems and permissions are caught as the write would meet them), and
    ``path`` must not be a folder. Raises :class:`OutputError` naming the option and path.
    """
    if path is None:
        return
    where = f"{option} {path}"
    folder = path.parent
    if not folder.exists():
        raise OutputError(f"{where}: the folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise OutputError(f"{where}: {str(folder)!r} is not a folder")
    if path.is_dir():
        raise OutputError(f"{where}: is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{where}: the file exists and is not writable")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=f".{path.name}.", suffix=".tmp"):
            pass
    except OSError as error:
        reason = error.strerror or str(error)
        raise OutputError(
            f"{where}: the folder {str(folder)!r} is not writable ({reason})"
        ) from error


def write_atomically(path: Path, write) -> Path:
    """Call ``write(temporary_path)`` for a new file in ``path``'s folder, then move it to
    ``path``.

    :func:`os.replace` is atomic within a file system: ``path`` keeps its old content or gets
    the complete new one, never a partial file; the temporary file is removed on failure. The
    new file has the permissions of the file it replaces, or those of a plain
    ``open(path, "w")``.
    """
    path = Path(path)
    temporary = _new_temporary(path)
    try:
        write(temporary)
        if path.exists():
            shutil.copymode(path, temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    return path


def _new_temporary(path: Path) -> Path:
    """A new empty file beside ``path`` (created as ``open`` would: mode 0o666 less umask)."""
    while True:
        candidate = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return candidate


def write_text_atomically(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` with :func:`write_atomically`."""
    return write_atomically(Path(path), lambda temporary: temporary.write_text(text, "utf-8"))
