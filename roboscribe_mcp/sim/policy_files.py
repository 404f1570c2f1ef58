"""Reading a policy file from disk into a PolicySource, with the checks every caller needs."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from roboscribe_mcp.models.eval import PolicySource

MAX_POLICY_BYTES = 1_000_000


class PolicyFileError(ValueError):
    """Raised when a policy path is missing, not a regular .py file, too large, not UTF-8, or outside its root."""


def load_policy_file(path: str | os.PathLike[str], root: Path | None = None) -> PolicySource:
    """Read `path` as a policy; with `root`, refuse anything whose real path is not inside `root`."""
    text = os.fspath(path)
    if not text or "\x00" in text:
        raise PolicyFileError("the policy path is empty or contains a NUL byte; give the path of a .py file")
    candidate = Path(text).expanduser()
    if root is not None and not candidate.is_absolute():
        candidate = root / candidate
    try:
        real = candidate.resolve(strict=True)
    except (OSError, RuntimeError):
        raise PolicyFileError(f"no policy file at {text!r}; check the path (relative paths start at {root or Path.cwd()})") from None
    if root is not None and not real.is_relative_to(root.resolve()):
        raise PolicyFileError(f"{text!r} resolves to {real}, outside {root.resolve()}; policies must live under the working directory, "
                              "or pass the code itself instead of a path")
    info = real.stat()
    if not stat.S_ISREG(info.st_mode):
        raise PolicyFileError(f"{text!r} is not a regular file; give the path of a .py file")
    if real.suffix != ".py":
        raise PolicyFileError(f"{text!r} is not a .py file; a policy is a Python file with reset() and get_action(obs)")
    if info.st_size > MAX_POLICY_BYTES:
        raise PolicyFileError(f"{text!r} is {info.st_size} bytes; a policy file may be at most {MAX_POLICY_BYTES} bytes")
    try:
        code = real.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise PolicyFileError(f"{text!r} is not UTF-8 text") from None
    return PolicySource(code=code, filename=real.name)
