"""Reading and searching robosuite's installed source, confined to its package directory.

Nothing here imports robosuite: the package is located with importlib.util.find_spec and dotted
names are resolved by walking its directory and parsing files with `ast`, so reading source never
pays robosuite's import time or initialises MuJoCo in the server process.
"""

from __future__ import annotations

import ast
import difflib
import fnmatch
import importlib.util
import keyword
import os
import re
import stat
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from roboscribe_mcp.models.source import SourceChunk, SourceHit, SourceKind, SourceSearch
from roboscribe_mcp.errors import (
    FileTooLarge,
    NextStep,
    InvalidPattern,
    InvalidTarget,
    LineOutOfRange,
    NameNotFound,
    NotAFile,
    NotTextFile,
    PathNotFound,
    PathOutsidePackage,
    RobosuiteNotFound,
    SourceAccessError,
    UnsupportedFileType,
)

try:  # Python >= 3.11
    from re import _parser as _sre_parse
except ImportError:  # pragma: no cover - Python 3.10
    import sre_parse as _sre_parse  # type: ignore[no-redef]

READ_TOOL = "read_robosuite_source"
SEARCH_TOOL = "search_robosuite_source"

MAX_TARGET_CHARS = 1000
MAX_FILE_BYTES = 2 * 1024 * 1024
MAX_LINES = 1000
MAX_TEXT_BYTES = 60_000
MAX_SHOWN_LINE_CHARS = 2000
MAX_HIT_CHARS = 300
MAX_PATTERN_CHARS = 500
MAX_GLOB_CHARS = 200
MAX_HITS = 1000
MAX_CONTEXT = 10
SEARCH_BUDGET_S = 5.0
# Regex cost grows with line length; robosuite's longest source line is ~350 characters.
MAX_MATCHED_LINE_CHARS = 2000
# Bounds re-export and base-class chasing so a cyclic import graph cannot loop.
MAX_RESOLVE_HOPS = 64

TEXT_SUFFIXES = frozenset({".py", ".xml", ".json", ".txt", ".md", ".rst", ".yaml", ".yml", ".toml", ".cfg", ".ini"})
DEFAULT_SEARCH_SUFFIXES = frozenset({".py"})

_SEARCH_THE_FILE = NextStep("search_source", "with path_glob set to that file instead")
_EXAMPLES = (
    "give a path relative to it such as 'environments/manipulation/lift.py' "
    "or a dotted name like 'robosuite.environments.manipulation.lift.Lift'"
)
_DRIVE_RE = re.compile(r"^[A-Za-z]:")
_URL_RE = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://|^file:", re.IGNORECASE)
_LINE_SPLIT_RE = re.compile(r"\r\n|\r|\n")
_REPEAT_OPS = frozenset({"MAX_REPEAT", "MIN_REPEAT", "POSSESSIVE_REPEAT"})


def robosuite_root() -> Path:
    """The real path of the installed robosuite package directory, found without importing it."""
    try:
        spec = importlib.util.find_spec("robosuite")
    except (ImportError, ValueError) as exc:
        raise RobosuiteNotFound(f"cannot locate robosuite ({exc}); install it with 'pip install robosuite==1.5.2'") from exc
    if spec is None or not spec.submodule_search_locations:
        raise RobosuiteNotFound("robosuite is not installed in this Python environment; install it with 'pip install robosuite==1.5.2'")
    return Path(next(iter(spec.submodule_search_locations))).resolve(strict=True)


def _package_root(root: Path | None) -> Path:
    if root is None:
        return robosuite_root()
    try:
        resolved = Path(root).resolve(strict=True)
    except OSError as exc:
        raise RobosuiteNotFound(f"source root {str(root)!r} does not exist") from exc
    if not resolved.is_dir():
        raise RobosuiteNotFound(f"source root {str(root)!r} is not a directory")
    return resolved


# ---------------------------------------------------------------- target checks


def _clean_target(target: object) -> str:
    """The stripped target, or InvalidTarget for anything that is neither a plain path nor a dotted name."""
    if not isinstance(target, str):
        raise InvalidTarget(f"target must be a string; {_EXAMPLES}")
    if len(target) > MAX_TARGET_CHARS:
        raise InvalidTarget(f"target is {len(target)} characters long (limit {MAX_TARGET_CHARS}); {_EXAMPLES}")
    cleaned = target.strip()
    if not cleaned:
        raise InvalidTarget(f"target is empty; {_EXAMPLES}")
    if "\x00" in cleaned:
        raise InvalidTarget(f"target contains a NUL byte; {_EXAMPLES}")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in cleaned):
        raise InvalidTarget(f"target {cleaned!r} contains control characters; {_EXAMPLES}")
    if "\\" in cleaned:
        raise InvalidTarget(f"target {cleaned!r} contains a backslash; separate path parts with '/' and {_EXAMPLES}")
    if _URL_RE.match(cleaned):
        raise InvalidTarget(f"target {cleaned!r} looks like a URL; only files inside the installed robosuite package are served, so {_EXAMPLES}")
    if _DRIVE_RE.match(cleaned):
        raise InvalidTarget(f"target {cleaned!r} looks like a Windows drive path; {_EXAMPLES}")
    return cleaned


def _looks_like_path(target: str, root: Path) -> bool:
    if "/" in target or target.startswith((".", "~")):
        return True
    if PurePosixPath(target).suffix.lower() in TEXT_SUFFIXES:
        return True
    # A bare file name such as 'LICENSE' or 'setup.cfg' at the package root.
    return os.path.lexists(root / target)


def _contained_real_path(target: str, root: Path) -> Path:
    """The symlink-free path `target` names, checked to lie inside `root` by path component."""
    if target.startswith("~"):
        raise PathOutsidePackage(f"{target!r}: '~' paths are not expanded and would leave the robosuite package; {_EXAMPLES}")
    pure = PurePosixPath(target)
    if ".." in pure.parts:
        raise PathOutsidePackage(f"{target!r} is outside the robosuite package ('..' is not allowed); {_EXAMPLES}")
    if pure.is_absolute():
        candidate = Path(target)
    else:
        parts = pure.parts
        if parts and parts[0] == "robosuite" and not os.path.lexists(root / "robosuite"):
            parts = parts[1:]
        candidate = root.joinpath(*parts)
    real = Path(os.path.realpath(candidate))
    if not real.is_relative_to(root):
        how = "it is a symlink that points out of it" if not pure.is_absolute() else "it is an absolute path elsewhere"
        raise PathOutsidePackage(f"{target!r} is outside the robosuite package ({how}); {_EXAMPLES}")
    return real


def _missing_path(target: str, real: Path, root: Path) -> PathNotFound:
    current = root
    for part in real.relative_to(root).parts:
        nxt = current / part
        if not os.path.lexists(nxt):
            try:
                names = sorted(os.listdir(current))
            except OSError:
                names = []
            close = difflib.get_close_matches(part, names, n=3, cutoff=0.6)
            where = current.relative_to(root).as_posix()
            prefix = "" if where == "." else where + "/"
            if close:
                guesses = " or ".join(repr(prefix + name) for name in close)
                return PathNotFound(f"{target!r} does not exist in the robosuite package; did you mean {guesses}?")
            break
        current = nxt
    return PathNotFound(f"{target!r} does not exist in the robosuite package; {_EXAMPLES}",
                        NextStep("search_source", "to find the file"))


def _file_kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "directory"
    if stat.S_ISFIFO(mode):
        return "FIFO"
    if stat.S_ISSOCK(mode):
        return "socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device"
    return "special file"


def _directory_hint(real: Path, root: Path) -> str:
    try:
        names = sorted(name for name in os.listdir(real) if not name.startswith((".", "__pycache__")))
    except OSError:
        return ""
    rel = real.relative_to(root).as_posix()
    prefix = "" if rel == "." else rel + "/"
    shown = ", ".join(repr(prefix + name) for name in names[:8])
    more = ", ..." if len(names) > 8 else ""
    return f"; it contains {shown}{more}" if shown else ""


def _read_text(real: Path, target: str, root: Path) -> str:
    """The UTF-8 text of a regular, small, contained file; refuses everything else with a named error."""
    try:
        st = os.stat(real)
    except FileNotFoundError as exc:
        raise _missing_path(target, real, root) from exc
    except OSError as exc:
        raise PathNotFound(f"{target!r} cannot be resolved ({exc.strerror}, e.g. a symlink loop); {_EXAMPLES}") from exc
    if not stat.S_ISREG(st.st_mode):
        kind = _file_kind(st.st_mode)
        hint = _directory_hint(real, root) if kind == "directory" else ""
        raise NotAFile(f"{target!r} is a {kind}, not a regular file; give a source file path{hint}")
    if real.suffix.lower() not in TEXT_SUFFIXES:
        allowed = ", ".join(sorted(TEXT_SUFFIXES))
        raise UnsupportedFileType(f"{target!r} is not a text source file; only {allowed} files are served")
    if st.st_size > MAX_FILE_BYTES:
        raise FileTooLarge(f"{target!r} is {st.st_size} bytes (limit {MAX_FILE_BYTES})", _SEARCH_THE_FILE)
    # Binary read so size and NUL checks see raw bytes; O_NOFOLLOW/O_NONBLOCK guard against the file being
    # swapped for a symlink or FIFO between the checks above and the open.
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(real, flags)
    except OSError as exc:
        raise NotAFile(f"{target!r} could not be opened as a regular file ({exc.strerror}); try again or give another path") from exc
    with os.fdopen(fd, "rb") as handle:
        if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
            raise NotAFile(f"{target!r} changed while being opened; give a regular source file")
        data = handle.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise FileTooLarge(f"{target!r} is over {MAX_FILE_BYTES} bytes", _SEARCH_THE_FILE)
    if b"\x00" in data:
        raise NotTextFile(f"{target!r} contains NUL bytes, so it is binary, not source; give a .py, .xml or .json file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NotTextFile(f"{target!r} is not UTF-8 text (byte {exc.start}); give a .py, .xml or .json file") from exc


def _split_lines(text: str) -> list[str]:
    # Split only on the newlines Python's tokenizer counts, so numbers agree with ast line numbers.
    lines = _LINE_SPLIT_RE.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


# ---------------------------------------------------------------- dotted names


@dataclass
class _Module:
    parts: tuple[str, ...]  # module path below 'robosuite'
    path: Path
    is_package: bool
    tree: ast.Module
    lines: list[str]

    @property
    def dotted(self) -> str:
        return ".".join(("robosuite", *self.parts))


@dataclass
class _Found:
    module: _Module
    node: ast.stmt | None  # None: the module itself
    qualname: tuple[str, ...] = ()
    notes: list[str] = field(default_factory=list)

    @property
    def dotted(self) -> str:
        return ".".join((self.module.dotted, *self.qualname))


def _nested_bodies(stmt: ast.stmt) -> list[list[ast.stmt]]:
    """Statement lists that still belong to the enclosing scope (if/try/with/loops), not new scopes."""
    bodies: list[list[ast.stmt]] = []
    for name in ("body", "orelse", "finalbody"):
        value = getattr(stmt, name, None)
        if isinstance(value, list):
            bodies.append(value)
    for handler in getattr(stmt, "handlers", []) or []:
        bodies.append(handler.body)
    for case in getattr(stmt, "cases", []) or []:
        bodies.append(case.body)
    return bodies


_SCOPE_TYPES = (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)


def _walk_scope(body: list[ast.stmt]) -> list[ast.stmt]:
    out: list[ast.stmt] = []
    for stmt in body:
        out.append(stmt)
        if not isinstance(stmt, _SCOPE_TYPES):
            for inner in _nested_bodies(stmt):
                out.extend(_walk_scope(inner))
    return out


def _bound_names(stmt: ast.stmt) -> list[str]:
    if isinstance(stmt, _SCOPE_TYPES):
        return [stmt.name]
    targets: list[ast.expr] = []
    if isinstance(stmt, ast.Assign):
        targets = list(stmt.targets)
    elif isinstance(stmt, (ast.AnnAssign, ast.AugAssign)):
        targets = [stmt.target]
    names: list[str] = []
    while targets:
        expr = targets.pop()
        if isinstance(expr, ast.Name):
            names.append(expr.id)
        elif isinstance(expr, (ast.Tuple, ast.List)):
            targets.extend(expr.elts)
    return names


def _definitions(body: list[ast.stmt], name: str) -> list[ast.stmt]:
    return [stmt for stmt in _walk_scope(body) if not isinstance(stmt, ast.AugAssign) and name in _bound_names(stmt)]


def _member_names(body: list[ast.stmt]) -> list[str]:
    names: set[str] = set()
    for stmt in _walk_scope(body):
        names.update(_bound_names(stmt))
        if isinstance(stmt, (ast.Import, ast.ImportFrom)):
            for alias in stmt.names:
                if alias.name != "*":
                    names.add(alias.asname or alias.name.split(".")[0])
    return sorted(names)


def _span(node: ast.stmt) -> tuple[int, int]:
    decorators = getattr(node, "decorator_list", []) or []
    start = min([node.lineno, *(d.lineno for d in decorators)])
    return start, node.end_lineno or node.lineno


def _kind(node: ast.stmt | None) -> SourceKind:
    if node is None:
        return "module"
    if isinstance(node, ast.ClassDef):
        return "class"
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        return "function"
    return "assignment"


def _expr_parts(expr: ast.expr) -> list[str] | None:
    """['a', 'b', 'C'] for the base-class expression a.b.C; None for anything that is not a plain name chain."""
    parts: list[str] = []
    while isinstance(expr, ast.Attribute):
        parts.append(expr.attr)
        expr = expr.value
    if not isinstance(expr, ast.Name):
        return None
    parts.append(expr.id)
    return parts[::-1]


class _Resolver:
    """Resolves dotted names within one package root; one instance per call, so its parse cache never outlives it."""

    def __init__(self, root: Path, target: str) -> None:
        self.root = root
        self.target = target
        self.hops = 0
        self.modules: dict[tuple[str, ...], _Module] = {}

    def _hop(self) -> None:
        self.hops += 1
        if self.hops > MAX_RESOLVE_HOPS:
            raise NameNotFound(f"{self.target!r} goes through too many re-exports or base classes to follow; give the defining module's dotted name")

    def module(self, parts: tuple[str, ...]) -> _Module | None:
        if parts in self.modules:
            return self.modules[parts]
        base = self.root.joinpath(*parts)
        for candidate, is_package in ((base / "__init__.py", True), (base.with_name(base.name + ".py"), False)):
            if not parts and not is_package:
                continue
            if not os.path.lexists(candidate):
                continue
            rel = candidate.relative_to(self.root).as_posix()
            real = _contained_real_path(rel, self.root)
            text = _read_text(real, rel, self.root)
            try:
                # robosuite's own invalid string escapes would otherwise warn on every parse.
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", (SyntaxWarning, DeprecationWarning))
                    tree = ast.parse(text, filename=rel)
            except SyntaxError as exc:
                raise NameNotFound(f"{rel} does not parse ({exc.msg}, line {exc.lineno})",
                                   NextStep("read_source", f"on {rel!r} to read it as a file")) from exc
            module = _Module(parts=parts, path=candidate, is_package=is_package, tree=tree, lines=_split_lines(text))
            self.modules[parts] = module
            return module
        return None

    def resolve(self, parts: tuple[str, ...]) -> _Found:
        self._hop()
        for cut in range(len(parts), -1, -1):
            module = self.module(parts[:cut])
            if module is not None:
                rest = parts[cut:]
                found = _Found(module=module, node=None)
                return self.descend(found, rest) if rest else found
        raise NameNotFound(f"robosuite has no package __init__.py at its root; give a file path instead, {_EXAMPLES}")

    def _import_source(self, module: _Module, name: str) -> str | None:
        """Dotted name that the module-level import binding `name` refers to, if any."""
        for stmt in _walk_scope(module.tree.body):
            if isinstance(stmt, ast.Import):
                for alias in stmt.names:
                    if alias.asname == name:
                        return alias.name
                    if alias.asname is None and alias.name.split(".")[0] == name:
                        return name
            elif isinstance(stmt, ast.ImportFrom):
                for alias in stmt.names:
                    if alias.name != "*" and (alias.asname or alias.name) == name:
                        origin = self._from_module(module, stmt)
                        return f"{origin}.{alias.name}" if origin else None
        return None

    def _from_module(self, module: _Module, stmt: ast.ImportFrom) -> str | None:
        if not stmt.level:
            return stmt.module
        package = module.parts if module.is_package else module.parts[:-1]
        up = stmt.level - 1
        if up > len(package):
            return None
        base = ("robosuite", *package[: len(package) - up])
        return ".".join(base + tuple(stmt.module.split("."))) if stmt.module else ".".join(base)

    def _star_sources(self, module: _Module) -> list[str]:
        sources = []
        for stmt in _walk_scope(module.tree.body):
            if isinstance(stmt, ast.ImportFrom) and any(alias.name == "*" for alias in stmt.names):
                origin = self._from_module(module, stmt)
                if origin:
                    sources.append(origin)
        return sources

    def _internal(self, dotted: str) -> tuple[str, ...] | None:
        parts = tuple(dotted.split("."))
        return parts[1:] if parts[0] == "robosuite" else None

    def _module_member(self, module: _Module, name: str, rest: tuple[str, ...]) -> _Found:
        """Look `name` up at module level: own definitions, then re-exports, then star imports."""
        defs = _definitions(module.tree.body, name)
        if defs:
            found = _Found(module=module, node=defs[0], qualname=(name,))
            if len(defs) > 1:
                found.notes.append(f"{name} is also bound at line(s) {', '.join(str(_span(d)[0]) for d in defs[1:])}.")
            return self.descend(found, rest) if rest else found
        source = self._import_source(module, name)
        if source is not None:
            internal = self._internal(source)
            if internal is None:
                raise NameNotFound(f"{name!r} in {module.dotted} is imported from {source!r}, which is not part of robosuite; read that library's own documentation")
            inner = self.resolve(internal + rest)
            inner.notes.append(f"{module.dotted}.{name} is imported from {inner.module.dotted}.")
            return inner
        for star in self._star_sources(module):
            internal = self._internal(star)
            if internal is None:
                continue
            try:
                inner = self.resolve(internal + (name,) + rest)
            except NameNotFound:
                continue
            inner.notes.append(f"{module.dotted}.{name} comes from 'from {star} import *'.")
            return inner
        members = _member_names(module.tree.body)
        if module.is_package:
            members += sorted(_submodule_names(module.path.parent))
        raise self._unknown(name, module.dotted, members)

    def descend(self, found: _Found, names: tuple[str, ...]) -> _Found:
        if not names:
            return found
        name, rest = names[0], names[1:]
        if found.node is None:
            return self._module_member(found.module, name, rest)
        node = found.node
        if not isinstance(node, _SCOPE_TYPES):
            raise NameNotFound(f"{found.dotted} is an assignment, so it has no member {name!r}; read {found.dotted!r} itself")
        defs = _definitions(node.body, name)
        if defs:
            child = _Found(module=found.module, node=defs[0], qualname=found.qualname + (name,), notes=list(found.notes))
            if len(defs) > 1:
                child.notes.append(f"{name} is also bound at line(s) {', '.join(str(_span(d)[0]) for d in defs[1:])}.")
            return self.descend(child, rest)
        if isinstance(node, ast.ClassDef):
            inherited = self._inherited(found, name)
            if inherited is not None:
                # One note for the whole chain: the intermediate classes' notes would only repeat it.
                owner = inherited.dotted.rsplit(".", 1)[0]
                inherited.notes = [*found.notes, f"{found.dotted} does not define {name}; it inherits it from {owner}."]
                return self.descend(inherited, rest)
        raise self._unknown(name, found.dotted, _member_names(node.body))

    def _inherited(self, found: _Found, name: str) -> _Found | None:
        """The first definition of `name` along the bases, depth-first left to right (close to the MRO for robosuite's single inheritance)."""
        if not isinstance(found.node, ast.ClassDef):
            return None
        for base in found.node.bases:
            parts = _expr_parts(base)
            if parts is None:
                continue
            try:
                base_found = self._module_member(found.module, parts[0], tuple(parts[1:]))
            except NameNotFound:
                continue
            if not isinstance(base_found.node, ast.ClassDef):
                continue
            try:
                return self.descend(_Found(module=base_found.module, node=base_found.node, qualname=base_found.qualname), (name,))
            except NameNotFound:
                continue
        return None

    def _unknown(self, name: str, owner: str, members: list[str]) -> NameNotFound:
        close = difflib.get_close_matches(name, members, n=3, cutoff=0.6)
        if close:
            guesses = " or ".join(repr(f"{owner}.{c}") for c in close)
            return NameNotFound(f"{owner} has no {name!r}; did you mean {guesses}?")
        return NameNotFound(f"{owner} has no {name!r}",
                            NextStep("search_source", f"for 'def {name}' or 'class {name}' to find where it is defined"))


def _submodule_names(directory: Path) -> set[str]:
    names: set[str] = set()
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return names
    for entry in entries:
        if entry.name.endswith(".py") and entry.name != "__init__.py":
            names.add(entry.name[:-3])
        elif entry.is_dir(follow_symlinks=False) and os.path.exists(os.path.join(entry.path, "__init__.py")):
            names.add(entry.name)
    return names


def _dotted_parts(target: str) -> tuple[str, ...]:
    parts = target.split(".")
    for part in parts:
        if not part.isidentifier() or keyword.iskeyword(part):
            raise InvalidTarget(f"{target!r} is not a valid dotted name ({part!r} is not a Python identifier); {_EXAMPLES}")
    # Accept names given relative to the package ('environments.manipulation.door.Door').
    return tuple(parts[1:]) if parts[0] == "robosuite" else tuple(parts)


# ---------------------------------------------------------------- chunks


def _numbered(number: int, line: str) -> str:
    if len(line) > MAX_SHOWN_LINE_CHARS:
        line = f"{line[:MAX_SHOWN_LINE_CHARS]} ... [{len(line) - MAX_SHOWN_LINE_CHARS} more characters]"
    return f"{number:>5}| {line}"


def _chunk(
    *,
    target: str,
    rel: str,
    lines: list[str],
    window: tuple[int, int],
    start_line: int | None,
    max_lines: int,
    kind: SourceKind,
    found: _Found | None,
) -> SourceChunk:
    total = len(lines)
    first, last = window
    is_object = kind not in ("file", "module")
    label = f"{kind} {'.'.join(found.qualname)}" if is_object and found else rel
    if total == 0:
        return SourceChunk(
            target=target, path=rel, kind=kind, qualified_name=found.dotted if found else None,
            start_line=1, end_line=0, total_lines=0, text="", truncated=False, message=f"{rel} is empty.",
        )
    start = first if start_line is None else start_line
    if not isinstance(start, int) or not first <= start <= last:
        raise LineOutOfRange(f"start_line={start_line} is outside {label} (lines {first}-{last}); pass a start_line in that range")
    limit = min(max(int(max_lines), 1), MAX_LINES)
    stop = min(last, start + limit - 1)
    shown: list[str] = []
    size = 0
    byte_capped = False
    for number in range(start, stop + 1):
        row = _numbered(number, lines[number - 1])
        row_bytes = len(row.encode("utf-8")) + 1
        if shown and size + row_bytes > MAX_TEXT_BYTES:
            byte_capped = True
            break
        shown.append(row)
        size += row_bytes
    end = start + len(shown) - 1
    truncated = end < last
    next_start = end + 1 if truncated else None
    if is_object:
        lines_word = f"line {first}" if first == last else f"lines {first}-{last}"
        where = f"{label}, {lines_word} of {rel} ({total} lines)"
        message = f"Showing {where}." if not truncated and start == first else f"Showing lines {start}-{end} of {where}."
        if truncated:
            message += f" Call {READ_TOOL} with the same target and start_line={next_start} for more."
    else:
        message = f"Showing lines {start}-{end} of {total}."
        if truncated:
            message += f" Call {READ_TOOL} with start_line={next_start} for more."
    if byte_capped:
        message += f" (Stopped at the {MAX_TEXT_BYTES // 1000} KB text limit.)"
    if found and found.notes:
        message += " " + " ".join(dict.fromkeys(found.notes))
    object_range = (first, last) if is_object else (None, None)
    return SourceChunk(
        target=target,
        path=rel,
        kind=kind,
        qualified_name=found.dotted if found else None,
        object_start_line=object_range[0],
        object_end_line=object_range[1],
        start_line=start,
        end_line=end,
        total_lines=total,
        text="\n".join(shown),
        truncated=truncated,
        next_start_line=next_start,
        message=message,
    )


def read_source(target: str, start_line: int | None = None, max_lines: int = 200, *, root: Path | None = None) -> SourceChunk:
    """Numbered source for a robosuite file path or dotted name (module, class, function, method, assignment).

    A dotted name returns exactly the object's lines, decorators included, following re-exports and
    inherited methods; a path or module returns a page of at most `max_lines` (capped at 1000) lines.
    `root` replaces the installed package directory (tests use a fake tree).
    """
    package = _package_root(root)
    cleaned = _clean_target(target)
    if _looks_like_path(cleaned, package):
        real = _contained_real_path(cleaned, package)
        text = _read_text(real, cleaned, package)
        lines = _split_lines(text)
        rel = real.relative_to(package).as_posix()
        return _chunk(target=cleaned, rel=rel, lines=lines, window=(1, max(len(lines), 1)),
                      start_line=start_line, max_lines=max_lines, kind="file", found=None)
    resolver = _Resolver(package, cleaned)
    found = resolver.resolve(_dotted_parts(cleaned))
    rel = found.module.path.relative_to(package).as_posix()
    lines = found.module.lines
    window = _span(found.node) if found.node is not None else (1, max(len(lines), 1))
    return _chunk(target=cleaned, rel=rel, lines=lines, window=window, start_line=start_line,
                  max_lines=max_lines, kind=_kind(found.node), found=found)


# ---------------------------------------------------------------- search


def _backtracking_risk(items: object, in_repeat: bool) -> bool:
    """True when a repeat sits inside an unbounded repeat, e.g. '(a+)+', the classic exponential case."""
    for op, av in items:  # type: ignore[attr-defined]
        name = getattr(op, "name", str(op))
        if name in _REPEAT_OPS:
            low, high, sub = av
            if in_repeat and high > 1:
                return True
            if _backtracking_risk(sub, in_repeat or high > 100):
                return True
        elif name == "SUBPATTERN":
            if _backtracking_risk(av[-1], in_repeat):
                return True
        elif name == "BRANCH":
            if any(_backtracking_risk(branch, in_repeat) for branch in av[1]):
                return True
        elif name in ("ASSERT", "ASSERT_NOT"):
            if _backtracking_risk(av[1], in_repeat):
                return True
        elif name == "ATOMIC_GROUP":
            if _backtracking_risk(av, in_repeat):
                return True
        elif name == "GROUPREF_EXISTS":
            if any(branch is not None and _backtracking_risk(branch, in_repeat) for branch in av[1:]):
                return True
    return False


def _compile_pattern(pattern: object, regex: bool, case_sensitive: bool) -> re.Pattern[str]:
    if not isinstance(pattern, str) or pattern == "":
        raise InvalidPattern("the search pattern is empty; give text such as 'def _check_success', or a regex with regex=true")
    if len(pattern) > MAX_PATTERN_CHARS:
        raise InvalidPattern(f"the search pattern is {len(pattern)} characters long (limit {MAX_PATTERN_CHARS}); search for a shorter, distinctive part")
    if "\x00" in pattern or "\n" in pattern or "\r" in pattern:
        raise InvalidPattern("the search pattern contains a NUL or newline; searches match within one line, so give a single-line pattern")
    flags = 0 if case_sensitive else re.IGNORECASE
    if not regex:
        return re.compile(re.escape(pattern), flags)
    try:
        compiled = re.compile(pattern, flags)
    except re.error as exc:
        where = f" at position {exc.pos}" if exc.pos is not None else ""
        raise InvalidPattern(f"invalid regex {pattern!r}: {exc.msg}{where}; fix it, or search for the literal text",
                             NextStep("search_source", "without regex")) from exc
    if _backtracking_risk(_sre_parse.parse(pattern, flags), in_repeat=False):
        raise InvalidPattern(
            f"regex {pattern!r} repeats a group that itself repeats (like '(a+)+'), which can take exponential time; "
            "rewrite it without a quantifier inside a repeated group"
        )
    return compiled


def _clean_glob(path_glob: str | None) -> str | None:
    if path_glob is None:
        return None
    if not isinstance(path_glob, str) or not path_glob.strip():
        raise InvalidPattern("path_glob is empty; omit it to search .py files, or give one like 'environments/**/*.py' or '*.xml'")
    glob = path_glob.strip()
    if len(glob) > MAX_GLOB_CHARS:
        raise InvalidPattern(f"path_glob is {len(glob)} characters long (limit {MAX_GLOB_CHARS}); give a shorter one like '*.xml'")
    if any(ord(ch) < 32 for ch in glob) or "\\" in glob:
        raise InvalidPattern(f"path_glob {glob!r} contains control characters or backslashes; use '/' like 'models/assets/**/*.xml'")
    pure = PurePosixPath(glob)
    if pure.is_absolute() or ".." in pure.parts or glob.startswith("~"):
        raise InvalidPattern(f"path_glob {glob!r} must be relative to the robosuite package, like 'environments/**/*.py'")
    if pure.parts and pure.parts[0] == "robosuite":
        glob = PurePosixPath(*pure.parts[1:]).as_posix() if len(pure.parts) > 1 else "*"
    return glob


def _glob_matches(rel: str, glob: str) -> bool:
    if "/" not in glob:
        return fnmatch.fnmatchcase(rel.rsplit("/", 1)[-1], glob)
    # fnmatch's '*' already crosses '/', so '**/' only needs to also match zero directories.
    return fnmatch.fnmatchcase(rel, glob) or fnmatch.fnmatchcase(rel, glob.replace("**/", ""))


def _candidate_files(root: Path, glob: str | None) -> list[tuple[Path, str]]:
    files: list[tuple[Path, str]] = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "__pycache__")
        for name in sorted(filenames):
            full = Path(dirpath) / name
            rel = full.relative_to(root).as_posix()
            suffix = full.suffix.lower()
            if glob is None:
                if suffix not in DEFAULT_SEARCH_SUFFIXES:
                    continue
            elif suffix not in TEXT_SUFFIXES or not _glob_matches(rel, glob):
                continue
            # Symlinks are skipped outright: out-links would escape, in-links would double count.
            if full.is_symlink():
                continue
            files.append((full, rel))
    return sorted(files, key=lambda item: item[1])


def _hit_text(line: str, match: re.Match[str]) -> str:
    line = line.rstrip()
    if len(line) <= MAX_HIT_CHARS:
        return line
    begin = max(0, min(match.start() - 100, len(line) - MAX_HIT_CHARS))
    snippet = line[begin : begin + MAX_HIT_CHARS - 2]
    return ("…" if begin else "") + snippet + ("…" if begin + len(snippet) < len(line) else "")


def search_source(
    pattern: str,
    regex: bool = False,
    path_glob: str | None = None,
    max_hits: int = 100,
    context: int = 0,
    *,
    case_sensitive: bool = False,
    root: Path | None = None,
    time_budget_s: float = SEARCH_BUDGET_S,
) -> SourceSearch:
    """Search robosuite's .py files (or the text files `path_glob` selects) line by line for text or a regex.

    Case-insensitive unless `case_sensitive`. Lists at most `max_hits` (capped at 1000) hits with `context`
    (capped at 10) lines either side, counts every hit, and stops after `time_budget_s` seconds.
    """
    package = _package_root(root)
    compiled = _compile_pattern(pattern, regex, case_sensitive)
    glob = _clean_glob(path_glob)
    limit = min(max(int(max_hits), 1), MAX_HITS)
    around = min(max(int(context), 0), MAX_CONTEXT)
    deadline = time.monotonic() + max(float(time_budget_s), 0.0)

    hits: list[SourceHit] = []
    total = 0
    searched = 0
    timed_out = False
    candidates = _candidate_files(package, glob)
    for full, rel in candidates:
        if time.monotonic() >= deadline:
            timed_out = True
            break
        try:
            real = _contained_real_path(rel, package)
            lines = _split_lines(_read_text(real, rel, package))
        except SourceAccessError:
            continue  # unreadable files (binary, oversize, special) are simply not searched
        searched += 1
        for index, line in enumerate(lines):
            if index % 2000 == 1999 and time.monotonic() >= deadline:
                timed_out = True
                break
            match = compiled.search(line[:MAX_MATCHED_LINE_CHARS])
            if match is None:
                continue
            total += 1
            if len(hits) < limit:
                lo, hi = max(0, index - around), min(len(lines), index + around + 1)
                hits.append(
                    SourceHit(
                        path=rel,
                        line=index + 1,
                        text=_hit_text(line, match),
                        before=[_numbered(n + 1, lines[n][:MAX_HIT_CHARS]) for n in range(lo, index)],
                        after=[_numbered(n + 1, lines[n][:MAX_HIT_CHARS]) for n in range(index + 1, hi)],
                    )
                )
        if timed_out:
            break

    files_with_hits = len({hit.path for hit in hits})
    scope = f"path_glob {glob!r}" if glob else ".py files"
    if total == 0 and not timed_out:
        if not candidates:
            message = f"No files match {scope}; searchable files end in {', '.join(sorted(TEXT_SUFFIXES))}."
        else:
            message = f"No matches in {searched} {scope}; try a shorter pattern, regex=true, or path_glob='*.xml' for MJCF models."
    else:
        message = f"{total} hit(s) in {searched} file(s) searched ({scope})."
        if total > len(hits):
            message += f" Showing the first {len(hits)} (from {files_with_hits} file(s)); narrow the pattern or path_glob, or raise max_hits (up to {MAX_HITS})."
        if hits:
            message += f" Read around a hit with {READ_TOOL}(target=path, start_line=line)."
    if timed_out:
        message += (
            f" Stopped after the {time_budget_s:g} s time budget with {searched} of {len(candidates)} files searched, so counts are partial;"
            " narrow path_glob to search the rest."
        )
    return SourceSearch(
        pattern=pattern,
        regex=regex,
        case_sensitive=case_sensitive,
        path_glob=glob,
        hits=hits,
        total_hits=total,
        files_searched=searched,
        truncated=total > len(hits) or timed_out,
        timed_out=timed_out,
        message=message,
    )
