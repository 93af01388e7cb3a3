"""The cache of compiled step functions: one private folder per user, checked before every load.

Generated C is compiled into a shared library and loaded into the process, so whoever can
write the cache can run code as the user. The cache is therefore

- per user: ``$BIO2HAPTIC_CACHE`` if set, else ``$XDG_CACHE_HOME/bio2haptic/c`` (default
  ``~/.cache/bio2haptic/c``), never a shared temporary folder;
- created with mode 0700;
- checked before anything is loaded from it: the folder must be a folder owned by the
  current user and not writable by group or others (:class:`UnsafeCacheError` otherwise,
  with the fix in the message), and a library must be a regular file owned by the user and
  not writable by group or others — one that is not is never loaded, but compiled again and
  replaced.
"""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path


class UnsafeCacheError(RuntimeError):
    """The compile cache folder could be written by someone else, so nothing is loaded from it."""


def cache_folder() -> Path:
    """The compile cache folder, created (mode 0700) if missing and checked.

    Returns
    -------
    Path
        ``$BIO2HAPTIC_CACHE``, or ``$XDG_CACHE_HOME/bio2haptic/c``, or ``~/.cache/bio2haptic/c``.

    Raises
    ------
    UnsafeCacheError
        If the folder is not owned by the current user or is writable by group or others.
    """
    configured = os.environ.get("BIO2HAPTIC_CACHE")
    if configured:
        folder = Path(configured).expanduser()
    else:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        folder = Path(base) / "bio2haptic" / "c"
    if not folder.exists():
        folder.parent.mkdir(parents=True, exist_ok=True)
        try:
            folder.mkdir(mode=0o700)
        except FileExistsError:  # made by a concurrent run: checked below like any other
            pass
        else:
            os.chmod(folder, 0o700)  # mkdir's mode is masked by the umask; make it exact
    check_folder(folder)
    return folder


def _problem(info: os.stat_result) -> str | None:
    """What makes a file or folder unsafe to trust, or None."""
    if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
        return f"owned by uid {info.st_uid}, not by the current user (uid {os.geteuid()})"
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by group or others (mode {stat.S_IMODE(info.st_mode):04o})"
    return None


def check_folder(folder: Path) -> None:
    """Raise :class:`UnsafeCacheError` unless ``folder`` is a private folder of the current user.

    Parameters
    ----------
    folder : Path
        The compile cache folder.
    """
    info = os.stat(folder)
    if not stat.S_ISDIR(info.st_mode):
        raise UnsafeCacheError(f"compile cache {folder} is not a folder; remove it or set BIO2HAPTIC_CACHE")
    problem = _problem(info)
    if problem:
        raise UnsafeCacheError(f"compile cache {folder} is {problem}, so compiled code is not loaded from it; "
                               f"run 'chmod 700 {folder}' as its owner, or set BIO2HAPTIC_CACHE to a private folder")


def trusted_library(library: Path) -> bool:
    """Whether ``library`` exists as a regular file owned by the user and writable by no one else.

    Parameters
    ----------
    library : Path
        A shared library in a folder that :func:`check_folder` accepted.
    """
    try:
        info = os.lstat(library)  # a symbolic link is not trusted: it may point anywhere
    except FileNotFoundError:
        return False
    return stat.S_ISREG(info.st_mode) and _problem(info) is None


def build_library(compiler: str, name: str, code: str) -> Path | None:
    """The shared library built from ``code``, from the cache when a trusted one is there.

    Parameters
    ----------
    compiler : str
        The C compiler to run.
    name : str
        File name stem, unique for ``code`` (the function's name and a hash of the code).
    code : str
        C source.

    Returns
    -------
    Path or None
        The library to load, or None if the compiler failed.
    """
    folder = cache_folder()
    library = folder / f"{name}.so"
    if trusted_library(library):
        return library
    pid = os.getpid()
    c_file = folder / f"{name}.{pid}.c"
    partial = folder / f"{name}.{pid}.so.tmp"
    try:
        c_file.write_text(code)
        built = subprocess.run([compiler, "-O2", "-fPIC", "-shared", str(c_file), "-o", str(partial), "-lm"],
                               capture_output=True, text=True)
        if built.returncode != 0:
            return None
        os.chmod(partial, 0o700)
        os.replace(partial, library)  # atomic: replaces an untrusted file; a concurrent run sees all or nothing
    finally:
        for leftover in (c_file, partial):
            leftover.unlink(missing_ok=True)
    return library
