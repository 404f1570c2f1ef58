"""Reading a policy file from disk into a PolicySource, with the checks every caller needs (CLI, server, benches)."""

from __future__ import annotations

import ast
import os
import stat
from pathlib import Path

from roboscribe_mcp.models.eval import PolicySource
from roboscribe_mcp.errors import BadPolicyFile, PathNotAllowed

MAX_POLICY_BYTES = 1_000_000


def load_policy_file(path: str | os.PathLike[str], root: Path | None = None, max_bytes: int = MAX_POLICY_BYTES) -> PolicySource:
    """Read a .py policy file; with `root`, refuse anything whose real path could reach outside it."""
    path = os.fspath(path)
    if not path or "\0" in path:
        raise BadPolicyFile("path is empty or contains a NUL byte; pass a relative path such as 'policies/lift.py'")
    candidate = Path(os.path.expanduser(path)) if path.startswith("~") else Path(path)
    if not candidate.is_absolute():
        candidate = (root or Path.cwd()) / candidate
    try:
        real = candidate.resolve(strict=True)
    except FileNotFoundError:
        raise BadPolicyFile((f"no file at {path!r}" if Path(path).is_absolute() else f"no file {path!r} under {root or Path.cwd()}; relative paths start at the working directory")) from None
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise BadPolicyFile(f"cannot resolve {path!r}: {exc}") from exc
    # Compare by path component after resolving symlinks, so '/work/main2' is not inside '/work/main'
    # and a link that points out of the tree is refused.
    if root is not None and not real.is_relative_to(root.resolve()):
        raise PathNotAllowed(
            f"{path!r} resolves to {real}, outside the server's working directory {root}; "
            "copy the file into it or pass its contents as code"
        )
    if real.suffix != ".py":
        raise BadPolicyFile(f"{path!r} is not a .py file; a policy is a Python module with reset() and get_action(obs)")
    try:
        # O_NOFOLLOW and the inode check close the gap between resolving and opening (a swapped symlink).
        fd = os.open(real, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise BadPolicyFile(f"cannot open {path!r}: {exc.strerror}") from exc
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise BadPolicyFile(f"{path!r} is not a regular file (a directory or device?); name a .py file")
        before = real.stat()
        if (before.st_dev, before.st_ino) != (info.st_dev, info.st_ino):
            raise PathNotAllowed(f"{path!r} changed while it was opened; try again")
        if info.st_size > max_bytes:
            raise BadPolicyFile(f"{path!r} is {info.st_size} bytes, over the {max_bytes}-byte limit for a policy")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise BadPolicyFile(f"{path!r} is over the {max_bytes}-byte limit for a policy")
    try:
        code = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BadPolicyFile(f"{path!r} is not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    return PolicySource(code=code, filename=real.name)


def policy_constants(code: str) -> dict[str, object]:
    """A policy file's module-level constants (ENV, HORIZON, EXTRA_OBS, APPLIES_TO, ...), read without running it.

    Only assignments of literals count; a file that does not parse has none.
    """
    try:
        tree = ast.parse(code)
    except SyntaxError:
        return {}
    found: dict[str, object] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                found[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return found
