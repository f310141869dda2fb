"""crest: model-based force estimation for continuum robots (Aloi, 2022)."""

__version__ = "0.1.0"


def _private_matplotlib_dir() -> None:
    """Point matplotlib's config and font cache (``MPLCONFIGDIR``, default ``~/.config`` and
    ``~/.cache``) at a private folder in the temporary directory, so that a crest run writes
    nothing outside DIR -- unless the user set ``MPLCONFIGDIR`` themselves.  The folder is kept
    between runs (the font cache is built once); one not owned by this user is not used."""
    import os

    if os.environ.get("MPLCONFIGDIR"):
        return
    import tempfile

    uid = os.getuid() if hasattr(os, "getuid") else None
    path = os.path.join(tempfile.gettempdir(), f"crest-matplotlib-{uid if uid is not None else 'user'}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        if os.path.islink(path) or (uid is not None and os.lstat(path).st_uid != uid):
            path = tempfile.mkdtemp(prefix="crest-matplotlib-")
    except OSError:
        return
    os.environ["MPLCONFIGDIR"] = path


_private_matplotlib_dir()
