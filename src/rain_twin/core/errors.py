"""The one error type a user can cause (a scenario file, a CLI argument, a log file, a missing
system package); the CLI prints its message on one line and exits 2, without a traceback."""

from __future__ import annotations

from typing import Any


class UserError(Exception):
    """Something the user can fix; the message names the file/key/argument and what was expected."""


EGL_HELP = ("offscreen rendering needs EGL: install it with "
            "`sudo apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri` "
            "(MUJOCO_GL=egl; on a machine with a display MUJOCO_GL=glfw also works)")


class PluginError(UserError):
    """A plug-in (a scenario's own COAC or localiser, rain_twin.plugins) raised while the run called
    it: the message names its class, its file and the exception. The runner stops there and
    finishes the log as for Ctrl-C (apps/run.py), then reports it as any UserError."""


# An exception's text in a one-line message is cut to this many characters (a plug-in's may be
# a whole traceback or a megabyte of data): the line stays readable.
MAX_EXCEPTION_CHARS = 200


def value_text(value: Any) -> str:
    """``value``'s repr for a one-line message, cut to 60 characters and ``...`` past 80 (what a
    plug-in returned may be a megabyte long, and its ``__repr__`` may raise: then its type)."""
    try:
        text = repr(value)
    except Exception:                     # a __repr__ that raises: the type alone
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 80 else text[:60] + "..."


def exception_text(exc: BaseException) -> str:
    """``Type: message`` of ``exc`` on one line, cut to :data:`MAX_EXCEPTION_CHARS`."""
    try:
        text = " ".join(str(exc).split())
    except Exception:                     # a __str__ that raises: the type alone
        text = ""
    if len(text) > MAX_EXCEPTION_CHARS:
        text = text[:MAX_EXCEPTION_CHARS] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is the OS saying there is no room to write: ENOSPC (the file system is
    full) or EDQUOT (the user's quota is)."""
    import errno

    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)
