"""Reading, listing and searching robosuite's installed source, confined to its package directory.

Nothing here imports robosuite: the package is located with importlib.util.find_spec, and dotted names are
resolved by griffe's static analysis of files this module has read itself, after checking each lies inside the
package and is a small regular text file. So reading source never pays robosuite's import time, never
initialises MuJoCo in the server process, and never opens a FIFO or a file a symlink points out to.
"""

from __future__ import annotations

import difflib
import functools
import importlib.util
import keyword
import os
import stat
import time
import warnings
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import griffe
import regex as rx
from wcmatch import glob as wcglob

from roboscribe_mcp.errors import (FileTooLarge, InvalidPattern, InvalidTarget, LineOutOfRange, NameNotFound, NextStep,
                                   NotAFile, NotAFolder, NotTextFile, PathNotFound, PathOutsidePackage, RobosuiteNotFound,
                                   SourceAccessError, Surface, UnsupportedFileType)
from roboscribe_mcp.models.source import SourceChunk, SourceEntry, SourceHit, SourceKind, SourceListing, SourceSearch

# The paging and follow-up hints in results, worded for each surface (errors carry theirs as NextStep).
_HINTS: dict[str, dict[str, str]] = {
    "mcp": {
        "more_object": "Call read_robosuite_source with the same target and start_line={n} for more.",
        "more_lines": "Call read_robosuite_source with start_line={n} for more.",
        "more_entries": "Call list_robosuite_source with start={n} for more.",
        "read_entry": "Read a file with read_robosuite_source(target=path)",
        "list_below": ", or list every file below with recursive=true.",
        "read_hit": "Read around a hit with read_robosuite_source(target=path, start_line=line).",
        "narrow": "narrow the pattern or path_glob, or raise max_hits (up to {n}).",
    },
    "cli": {
        "more_object": "Run again with --start {n} for more.",
        "more_lines": "Run again with --start {n} for more.",
        "more_entries": "Run again with --start {n} for more.",
        "read_entry": "Read a file with `roboscribe-mcp source PATH`",
        "list_below": ", or list every file below with -r.",
        "read_hit": "Read around a hit with `roboscribe-mcp source PATH --start LINE`.",
        "narrow": "narrow the pattern or --glob.",
    },
}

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
MAX_ENTRIES = 500
SEARCH_BUDGET_S = 5.0
# A sane regex matches a 2000-character line in microseconds; one still running after this is backtracking.
MATCH_TIMEOUT_S = 0.2
# Regex cost grows with line length; robosuite's longest source line is ~350 characters.
MAX_MATCHED_LINE_CHARS = 2000
MAX_SUGGESTIONS = 3

# MJCF models (.xml), robot descriptions (.urdf, .xacro) and configs are served and searched next to the code.
TEXT_SUFFIXES = frozenset(
    {".py", ".xml", ".urdf", ".xacro", ".json", ".yaml", ".yml", ".toml", ".cfg", ".ini", ".txt", ".md", ".rst"}
)
GLOB_FLAGS = wcglob.GLOBSTAR | wcglob.MATCHBASE

_EXAMPLES = (
    "give a path relative to it such as 'environments/manipulation/lift.py' "
    "or a dotted name like 'robosuite.environments.manipulation.lift.Lift'"
)
_DRIVE_RE = rx.compile(r"^[A-Za-z]:")
_URL_RE = rx.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://|^file:", rx.IGNORECASE)
_LINE_SPLIT_RE = rx.compile(r"\r\n|\r|\n")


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


def _relative(real: Path, root: Path) -> str:
    rel = real.relative_to(root).as_posix()
    return "" if rel == "." else rel


# ---------------------------------------------------------------- paths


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


def _not_found(target: str, real: Path, root: Path) -> PathNotFound:
    """PathNotFound naming the closest entries in the deepest folder that exists, and pointing at its listing."""
    current = root
    for part in real.relative_to(root).parts:
        nxt = current / part
        if not os.path.lexists(nxt):
            break
        current = nxt
    else:
        return PathNotFound(f"{target!r} cannot be resolved; {_EXAMPLES}")
    names = _folder_names(current)
    folder = _relative(current, root)
    prefix = folder + "/" if folder else ""
    close = difflib.get_close_matches(real.relative_to(current).parts[0], names, n=MAX_SUGGESTIONS, cutoff=0.6)
    guess = f"; did you mean {' or '.join(repr(prefix + name) for name in close)}?" if close else "."
    return PathNotFound(f"{target!r} does not exist in the robosuite package{guess}",
                        next_step=NextStep("list_source", f"on {folder or '.'!r} to see the files there"))


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISREG, "file"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "device"),
             (stat.S_ISBLK, "device"))
    return next((name for test, name in kinds if test(mode)), "special file")


def _visible(names: list[str]) -> list[str]:
    return sorted(name for name in names if not name.startswith(".") and name != "__pycache__")


def _folder_names(folder: Path) -> list[str]:
    try:
        return _visible(os.listdir(folder))
    except OSError:
        return []


def _walk_files(root: Path, top: Path) -> list[str]:
    """Paths relative to `root` of the regular files below `top`, sorted; symlinks are left out, since links out
    would escape and links in would count twice."""
    files = []
    for dirpath, dirnames, filenames in os.walk(top):
        dirnames[:] = _visible(dirnames)
        below = _relative(Path(dirpath), root)
        files += [f"{below}/{name}" if below else name for name in _visible(filenames)
                  if not os.path.islink(os.path.join(dirpath, name))]
    return sorted(files)


def _stat(real: Path, target: str, root: Path) -> os.stat_result:
    """os.stat of a contained path; a missing or unresolvable one is PathNotFound with what to try instead."""
    try:
        return os.stat(real)
    except FileNotFoundError as exc:
        raise _not_found(target, real, root) from exc
    except OSError as exc:
        raise PathNotFound(f"{target!r} cannot be resolved ({exc.strerror}, e.g. a symlink loop); {_EXAMPLES}") from exc


def _read_text(real: Path, target: str, root: Path) -> str:
    """The UTF-8 text of a regular, small, contained file; refuses everything else with a named error."""
    st = _stat(real, target, root)
    if stat.S_ISDIR(st.st_mode):
        rel = _relative(real, root)
        names = _folder_names(real)
        shown = ", ".join(repr(f"{rel}/{name}" if rel else name) for name in names[:8])
        hint = f"; it contains {shown}{f' and {len(names) - 8} more' if len(names) > 8 else ''}" if shown else ""
        raise NotAFile(f"{target!r} is a directory, not a regular file{hint}.",
                       next_step=NextStep("list_source", f"on {rel or '.'!r} to see its files with their sizes"))
    if not stat.S_ISREG(st.st_mode):
        raise NotAFile(f"{target!r} is a {_file_kind(st.st_mode)}, not a regular file; give a source file path")
    if real.suffix.lower() not in TEXT_SUFFIXES:
        raise UnsupportedFileType(f"{target!r} is not a text source file; only {', '.join(sorted(TEXT_SUFFIXES))} files are served")
    too_large = NextStep("search_source", f"with path_glob={_relative(real, root)!r} to find the lines you need in it")
    if st.st_size > MAX_FILE_BYTES:
        raise FileTooLarge(f"{target!r} is {st.st_size} bytes (limit {MAX_FILE_BYTES}).", next_step=too_large)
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
        raise FileTooLarge(f"{target!r} is over {MAX_FILE_BYTES} bytes.", next_step=too_large)
    if b"\x00" in data:
        raise NotTextFile(f"{target!r} contains NUL bytes, so it is binary, not source; give a .py, .xml or .json file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NotTextFile(f"{target!r} is not UTF-8 text (byte {exc.start}); give a .py, .xml or .json file") from exc


def _split_lines(text: str) -> list[str]:
    # Split only on the newlines Python's tokenizer counts, so numbers agree with ast (and griffe) line numbers.
    lines = _LINE_SPLIT_RE.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


# ---------------------------------------------------------------- dotted names


@dataclass(frozen=True)
class _Package:
    """robosuite's modules as griffe sees them, built from files read through the checks above."""

    top: griffe.Module
    lines: dict[Path, list[str]]
    refused: dict[str, SourceAccessError]  # dotted module name -> why its file was not read
    named: dict[str, list[griffe.Object]]  # lower-cased name -> every definition of that name


def _tree_signature(root: Path) -> tuple[tuple[str, int, int], ...]:
    """What the package's Python files look like on disk, so an edited tree is parsed again."""
    stats = ((str(path), path.lstat()) for path in root.rglob("*.py"))
    return tuple(sorted((path, st.st_mtime_ns, st.st_size) for path, st in stats))


def _fresh(error: SourceAccessError) -> SourceAccessError:
    # A cached refusal is re-raised as a new instance so tracebacks never pile up on the shared one.
    return type(error)(error.message, error.next_step)


@functools.lru_cache(maxsize=4)
def _load_package(root: Path, signature: tuple) -> _Package:
    """Parse every module of the package at `root` (~0.3 s for robosuite) once per `signature` of its files."""
    collection = griffe.ModulesCollection()
    lines: dict[Path, list[str]] = {}
    refused: dict[str, SourceAccessError] = {}

    def visit(parts: tuple[str, ...], rel: str, parent: griffe.Module | None) -> griffe.Module | None:
        dotted = ".".join(("robosuite", *parts))
        try:
            real = _contained_real_path(rel, root)
            text = _read_text(real, rel, root)
            # robosuite's own invalid string escapes would otherwise warn on every parse.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", (SyntaxWarning, DeprecationWarning))
                module = griffe.visit(parts[-1] if parts else "robosuite", real, text, parent=parent,
                                      modules_collection=collection)
        except SourceAccessError as exc:
            refused[dotted] = exc
            return None
        except SyntaxError as exc:
            refused[dotted] = NameNotFound(f"{rel} does not parse ({exc.msg}, line {exc.lineno}).",
                                           next_step=NextStep("read_source", f"on {rel!r} to read it as a file"))
            return None
        lines[real] = _split_lines(text)
        if parent is not None:
            parent.set_member(parts[-1], module)
        return module

    def walk(module: griffe.Module, directory: Path, parts: tuple[str, ...]) -> None:
        for name in _folder_names(directory):
            path, rel = directory / name, "/".join((*parts, name))
            if name.endswith(".py"):
                if name != "__init__.py" and name[:-3].isidentifier():
                    visit((*parts, name[:-3]), rel, module)
            elif not name.isidentifier():
                continue
            elif path.is_symlink():
                # A linked folder is never walked (no loops); one that leaves the package is refused by name.
                try:
                    _contained_real_path(rel, root)
                except PathOutsidePackage as exc:
                    refused[".".join(("robosuite", *parts, name))] = exc
            elif path.is_dir() and os.path.lexists(path / "__init__.py"):
                package = visit((*parts, name), rel + "/__init__.py", module)
                if package is not None:
                    walk(package, path, (*parts, name))

    if not os.path.lexists(root / "__init__.py"):
        raise NameNotFound("this package has no __init__.py at its root, so it has no dotted names; give a file path instead.",
                           next_step=NextStep("list_source", "on '.' to see its files"))
    top = visit((), "__init__.py", None)
    if top is None:
        raise _fresh(refused["robosuite"])
    collection.set_member("robosuite", top)
    walk(top, root, ())
    loader = griffe.GriffeLoader(modules_collection=collection, allow_inspection=False)
    loader.expand_exports(top)
    loader.expand_wildcards(top, external=False)
    named: dict[str, list[griffe.Object]] = {}
    pending = [top]
    while pending:
        for member in pending.pop().members.values():
            if not member.is_alias:
                named.setdefault(member.name.lower(), []).append(member)
                if member.is_module or member.is_class:
                    pending.append(member)
    return _Package(top=top, lines=lines, refused=refused, named=named)


def _kind(obj: griffe.Object) -> SourceKind:
    if obj.is_module:
        return "module"
    if obj.is_class:
        return "class"
    if obj.is_function or "property" in obj.labels:
        return "function"
    return "assignment"


def _dotted_parts(target: str) -> tuple[str, ...]:
    parts = target.split(".")
    for part in parts:
        if not part.isidentifier() or keyword.iskeyword(part):
            raise InvalidTarget(f"{target!r} is not a valid dotted name ({part!r} is not a Python identifier); {_EXAMPLES}")
    # Accept names given relative to the package ('environments.manipulation.door.Door').
    return tuple(parts[1:]) if parts[0] == "robosuite" else tuple(parts)


def _where(obj: griffe.Object, root: Path) -> str:
    line = "" if obj.is_module else f", line {obj.lineno}"
    return f"{obj.path!r} ({_relative(Path(obj.filepath), root)}{line})"


def _name_not_found(package: _Package, root: Path, wanted: str, owner: griffe.Object, name: str) -> NameNotFound:
    """NameNotFound suggesting where the target's last name is defined, else the owner's closest members."""
    problem = f"{owner.path} has no {name!r}"
    last = wanted.rsplit(".", 1)[-1]
    defined: dict[tuple, griffe.Object] = {}
    for obj in sorted(package.named.get(last.lower(), []), key=lambda o: -difflib.SequenceMatcher(None, o.path, wanted).ratio()):
        # One suggestion per definition: a module linked in under two names holds the same lines twice.
        defined.setdefault((obj.filepath, obj.lineno), obj)
    if defined:
        more = f" (defined in {len(defined)} places; these are the closest)" if len(defined) > MAX_SUGGESTIONS else ""
        guesses = " or ".join(_where(obj, root) for obj in list(defined.values())[:MAX_SUGGESTIONS])
        return NameNotFound(f"{problem}; did you mean {guesses}?{more}")
    members = (owner.all_members if owner.is_class else owner.members).keys()
    close = difflib.get_close_matches(name, list(members), n=MAX_SUGGESTIONS, cutoff=0.6)
    if close:
        return NameNotFound(f"{problem}; did you mean {' or '.join(repr(f'{owner.path}.{c}') for c in close)}?")
    return NameNotFound(f"{problem}, and robosuite defines nothing named {last!r}.",
                        next_step=NextStep("search_source", f"for {last!r} to find where it is written"))


def _follow(package: _Package, owner: griffe.Object, name: str, alias: griffe.Alias) -> tuple[griffe.Object, str]:
    """The definition an import, star import or inherited member stands for, and a note saying which it was."""
    here = f"{owner.path}.{name}"
    try:
        target = alias.final_target
    except (griffe.AliasResolutionError, griffe.CyclicAliasError) as exc:
        path = alias.target_path
        for dotted, refusal in package.refused.items():
            if path == dotted or path.startswith(dotted + "."):
                raise _fresh(refusal) from exc
        if path.split(".")[0] != "robosuite":
            raise NameNotFound(f"{here} is imported from {path!r}, which is not part of robosuite; read that library's own documentation") from exc
        raise NameNotFound(f"{here} is imported from {path!r}, which robosuite does not define.",
                           next_step=NextStep("search_source", f"for {path.rsplit('.', 1)[-1]!r} to find it")) from exc
    if alias.inherited:
        return target, f"{owner.path} does not define {name}; it inherits it from {target.parent.path}."
    if alias.wildcard_imported:
        return target, f"{here} comes from 'from {target.module.path} import *'."
    return target, f"{here} is imported from {target.module.path}."


def _resolve(package: _Package, root: Path, parts: tuple[str, ...]) -> tuple[griffe.Object, list[str]]:
    wanted = ".".join(("robosuite", *parts))
    obj: griffe.Object = package.top
    notes: list[str] = []
    for name in parts:
        if not (obj.is_module or obj.is_class):
            raise NameNotFound(f"{obj.path} is a {_kind(obj)}, so it has no member {name!r}.",
                               next_step=NextStep("read_source", f"on {obj.path!r} to read it whole"))
        member = (obj.all_members if obj.is_class else obj.members).get(name)
        if member is None:
            refusal = package.refused.get(f"{obj.path}.{name}")
            raise _fresh(refusal) if refusal else _name_not_found(package, root, wanted, obj, name)
        if member.is_alias:
            member, note = _follow(package, obj, name, member)
            notes.append(note)
        obj = member
    if getattr(obj, "setter", None) is not None:
        notes.append(f"Its setter is at line {obj.setter.lineno}.")
    return obj, notes


def _object_window(obj: griffe.Object, lines: list[str]) -> tuple[int, int]:
    if obj.is_module:
        return 1, max(len(lines), 1)
    first = obj.lineno or 1
    if "property" in obj.labels:
        # griffe starts a property at its def line; the decorators above it belong to it.
        while first > 1 and lines[first - 2].lstrip().startswith("@"):
            first -= 1
    return first, obj.endlineno or first


# ---------------------------------------------------------------- reading


def _numbered(number: int, line: str) -> str:
    if len(line) > MAX_SHOWN_LINE_CHARS:
        line = f"{line[:MAX_SHOWN_LINE_CHARS]} ... [{len(line) - MAX_SHOWN_LINE_CHARS} more characters]"
    return f"{number:>5}| {line}"


def _chunk(*, target: str, rel: str, lines: list[str], window: tuple[int, int], start_line: int | None,
           max_lines: int, kind: SourceKind, obj: griffe.Object | None = None, notes: list[str] | tuple[()] = (),
           surface: Surface = "mcp") -> SourceChunk:
    hints = _HINTS[surface]
    total = len(lines)
    first, last = window
    qualname = obj.path if obj is not None else None
    is_object = kind not in ("file", "module")
    # 'function Thing.Inner.deep': the object's name below its module.
    label = f"{kind} {obj.path.removeprefix(obj.module.path + '.')}" if is_object and obj is not None else rel
    if total == 0:
        return SourceChunk(target=target, path=rel, kind=kind, qualified_name=qualname, start_line=1, end_line=0,
                           total_lines=0, text="", truncated=False, message=f"{rel} is empty.")
    start = first if start_line is None else start_line
    if not isinstance(start, int) or not first <= start <= last:
        raise LineOutOfRange(f"start_line={start_line} is outside {label} (lines {first}-{last}); pass a start_line in that range")
    stop = min(last, start + min(max(int(max_lines), 1), MAX_LINES) - 1)
    shown: list[str] = []
    size = 0
    for number in range(start, stop + 1):
        row = _numbered(number, lines[number - 1])
        size += len(row.encode("utf-8")) + 1
        if shown and size > MAX_TEXT_BYTES:
            break
        shown.append(row)
    end = start + len(shown) - 1
    truncated = end < last
    next_start = end + 1 if truncated else None
    if is_object:
        where = f"{label}, {f'line {first}' if first == last else f'lines {first}-{last}'} of {rel} ({total} lines)"
        message = f"Showing {where}." if not truncated and start == first else f"Showing lines {start}-{end} of {where}."
        if truncated:
            message += " " + hints["more_object"].format(n=next_start)
    else:
        message = f"Showing lines {start}-{end} of {total}."
        if truncated:
            message += " " + hints["more_lines"].format(n=next_start)
    if end < stop:
        message += f" (Stopped at the {MAX_TEXT_BYTES // 1000} KB text limit.)"
    if notes:
        message += " " + " ".join(dict.fromkeys(notes))
    return SourceChunk(target=target, path=rel, kind=kind, qualified_name=qualname,
                       object_start_line=first if is_object else None, object_end_line=last if is_object else None,
                       start_line=start, end_line=end, total_lines=total, text="\n".join(shown), truncated=truncated,
                       next_start_line=next_start, message=message)


def read_source(target: str, start_line: int | None = None, max_lines: int = 200, *, root: Path | None = None,
                surface: Surface = "mcp") -> SourceChunk:
    """Numbered source for a robosuite file path or dotted name (module, class, function, method, assignment).

    A dotted name returns exactly the object's lines, decorators included, following re-exports and
    inherited members; a path or module returns a page of at most `max_lines` (capped at 1000) lines.
    `root` replaces the installed package directory (tests use a fake tree).
    """
    package_root = _package_root(root)
    cleaned = _clean_target(target)
    if _looks_like_path(cleaned, package_root):
        real = _contained_real_path(cleaned, package_root)
        lines = _split_lines(_read_text(real, cleaned, package_root))
        return _chunk(target=cleaned, rel=_relative(real, package_root), lines=lines, window=(1, max(len(lines), 1)),
                      start_line=start_line, max_lines=max_lines, kind="file", surface=surface)
    parts = _dotted_parts(cleaned)
    package = _load_package(package_root, _tree_signature(package_root))
    obj, notes = _resolve(package, package_root, parts)
    lines = package.lines[Path(obj.filepath)]
    return _chunk(target=cleaned, rel=_relative(Path(obj.filepath), package_root), lines=lines,
                  window=_object_window(obj, lines), start_line=start_line, max_lines=max_lines, kind=_kind(obj),
                  obj=obj, notes=notes, surface=surface)


# ---------------------------------------------------------------- listing


def _entry(root: Path, rel: str) -> SourceEntry | None:
    """A listing entry for a real file or folder; symlinks and special files are left out, as the search leaves them."""
    path = root / rel
    try:
        st = os.lstat(path)
    except OSError:
        return None
    if stat.S_ISDIR(st.st_mode):
        return SourceEntry(path=rel + "/", kind="directory", entries=len(_folder_names(path)))
    if not stat.S_ISREG(st.st_mode):
        return None
    readable = path.suffix.lower() in TEXT_SUFFIXES and st.st_size <= MAX_FILE_BYTES
    return SourceEntry(path=rel, kind="file", size_bytes=st.st_size, readable=readable)


def list_source(folder: str = "", recursive: bool = False, start: int = 1, max_entries: int = 200, *,
                root: Path | None = None, surface: Surface = "mcp") -> SourceListing:
    """The files and folders in a robosuite folder ('' for the package root), with sizes, a page at a time.

    With `recursive`, every file below the folder instead of its direct entries. At most `max_entries` (capped
    at 500) per page from the 1-based `start`.
    """
    hints = _HINTS[surface]
    package_root = _package_root(root)
    cleaned = "." if isinstance(folder, str) and folder.strip() in ("", "/") else _clean_target(folder)
    real = _contained_real_path(cleaned, package_root)
    rel = _relative(real, package_root)
    st = _stat(real, cleaned, package_root)
    if not stat.S_ISDIR(st.st_mode):
        raise NotAFolder(f"{cleaned!r} is a {_file_kind(st.st_mode)}, not a folder.",
                         next_step=NextStep("read_source", f"on {rel!r} to read it"))
    names = _walk_files(package_root, real) if recursive else [f"{rel}/{n}" if rel else n for n in _folder_names(real)]
    entries = [entry for entry in (_entry(package_root, name) for name in names) if entry is not None]
    first = max(int(start), 1)
    page = entries[first - 1 : first - 1 + min(max(int(max_entries), 1), MAX_ENTRIES)]
    last = first + len(page) - 1
    what = f"{len(entries)} {'files below' if recursive else 'entries in'} {rel or 'the package root'}"
    if not page:
        message = f"Nothing to show at start={first}: there are {what}." if entries else f"There are {what}."
    else:
        message = f"Showing {first}-{last} of {what}."
        if last < len(entries):
            message += " " + hints["more_entries"].format(n=last + 1)
        message += " " + hints["read_entry"] + ("." if recursive else hints["list_below"])
    return SourceListing(folder=rel, recursive=recursive, entries=page, total_entries=len(entries), start=first,
                         next_start=last + 1 if page and last < len(entries) else None,
                         truncated=bool(page) and last < len(entries), message=message)


# ---------------------------------------------------------------- search


def _compile_pattern(pattern: object, is_regex: bool, case_sensitive: bool) -> rx.Pattern:
    if not isinstance(pattern, str) or pattern == "":
        raise InvalidPattern("the search pattern is empty; give text such as 'def _check_success', or a regex with regex=true")
    if len(pattern) > MAX_PATTERN_CHARS:
        raise InvalidPattern(f"the search pattern is {len(pattern)} characters long (limit {MAX_PATTERN_CHARS}); search for a shorter, distinctive part")
    if "\x00" in pattern or "\n" in pattern or "\r" in pattern:
        raise InvalidPattern("the search pattern contains a NUL or newline; searches match within one line, so give a single-line pattern")
    flags = 0 if case_sensitive else rx.IGNORECASE
    try:
        return rx.compile(pattern if is_regex else rx.escape(pattern), flags)
    except rx.error as exc:
        raise InvalidPattern(f"invalid regex {pattern!r}: {exc}; fix it, or search for the literal text with regex=false") from exc


def _compile_glob(path_glob: str | None) -> tuple[str | None, wcglob.WcMatcher | None]:
    """The glob relative to the package root and its matcher; '**' crosses folders, '*' does not."""
    if path_glob is None:
        return None, None
    if not isinstance(path_glob, str) or not path_glob.strip():
        raise InvalidPattern("path_glob is empty; omit it to search every text file, or give one like 'environments/**/*.py' or '*.xml'")
    glob = path_glob.strip()
    if len(glob) > MAX_GLOB_CHARS:
        raise InvalidPattern(f"path_glob is {len(glob)} characters long (limit {MAX_GLOB_CHARS}); give a shorter one like '*.xml'")
    if any(ord(ch) < 32 for ch in glob) or "\\" in glob:
        raise InvalidPattern(f"path_glob {glob!r} contains control characters or backslashes; use '/' like 'models/assets/**/*.xml'")
    pure = PurePosixPath(glob)
    if pure.is_absolute() or ".." in pure.parts or glob.startswith("~"):
        raise InvalidPattern(f"path_glob {glob!r} must be relative to the robosuite package, like 'environments/**/*.py'")
    if pure.parts and pure.parts[0] == "robosuite":
        glob = PurePosixPath(*pure.parts[1:]).as_posix() if len(pure.parts) > 1 else "**"
    return glob, wcglob.compile(glob, flags=GLOB_FLAGS)


def _candidate_files(root: Path, matcher: wcglob.WcMatcher | None) -> list[str]:
    return [rel for rel in _walk_files(root, root)
            if PurePosixPath(rel).suffix.lower() in TEXT_SUFFIXES and (matcher is None or matcher.match(rel))]


def _hit_text(line: str, match: rx.Match) -> str:
    line = line.rstrip()
    if len(line) <= MAX_HIT_CHARS:
        return line
    begin = max(0, min(match.start() - 100, len(line) - MAX_HIT_CHARS))
    snippet = line[begin : begin + MAX_HIT_CHARS - 2]
    return ("…" if begin else "") + snippet + ("…" if begin + len(snippet) < len(line) else "")


def hit_block(hit: SourceHit) -> str:
    """A hit as text: 'path:line: text' alone, or with its context lines around the hit line, marked '>'."""
    if not hit.before and not hit.after:
        return f"{hit.path}:{hit.line}: {hit.text}"
    return "\n".join([f"{hit.path}:{hit.line}", *hit.before, f"{hit.line:>5}> {hit.text}", *hit.after])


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
    surface: Surface = "mcp",
) -> SourceSearch:
    """Search robosuite's text files (code, MJCF and configs; those `path_glob` selects) line by line.

    Text, or a regex with `regex`; case-insensitive unless `case_sensitive`. Lists at most `max_hits` (capped at
    1000) hits with `context` (capped at 10) lines either side, counts every hit, and stops after `time_budget_s`
    seconds. A regex still matching one line after MATCH_TIMEOUT_S is backtracking and is refused.
    """
    hints = _HINTS[surface]
    package_root = _package_root(root)
    compiled = _compile_pattern(pattern, regex, case_sensitive)
    glob, matcher = _compile_glob(path_glob)
    limit = min(max(int(max_hits), 1), MAX_HITS)
    around = min(max(int(context), 0), MAX_CONTEXT)
    deadline = time.monotonic() + max(float(time_budget_s), 0.0)

    hits: list[SourceHit] = []
    total = searched = 0
    timed_out = False
    candidates = _candidate_files(package_root, matcher)
    for rel in candidates:
        if time.monotonic() >= deadline:
            timed_out = True
            break
        try:
            lines = _split_lines(_read_text(_contained_real_path(rel, package_root), rel, package_root))
        except SourceAccessError:
            continue  # unreadable files (binary, oversize, special) are simply not searched
        searched += 1
        for index, line in enumerate(lines):
            if index % 2000 == 1999 and time.monotonic() >= deadline:
                timed_out = True
                break
            try:
                match = compiled.search(line[:MAX_MATCHED_LINE_CHARS], timeout=MATCH_TIMEOUT_S)
            except TimeoutError as exc:
                raise InvalidPattern(
                    f"regex {pattern!r} was still matching line {index + 1} of {rel} after {MATCH_TIMEOUT_S:g} s, so it "
                    "backtracks catastrophically (a repeat over alternatives that overlap, like '(a|aa)+'); make the "
                    "repeated part unambiguous, or search for literal text with regex=false"
                ) from exc
            if match is None:
                continue
            total += 1
            if len(hits) < limit:
                lo, hi = max(0, index - around), min(len(lines), index + around + 1)
                hits.append(SourceHit(path=rel, line=index + 1, text=_hit_text(line, match),
                                      before=[_numbered(n + 1, lines[n][:MAX_HIT_CHARS]) for n in range(lo, index)],
                                      after=[_numbered(n + 1, lines[n][:MAX_HIT_CHARS]) for n in range(index + 1, hi)]))
        if timed_out:
            break

    scope = f"path_glob {glob!r}" if glob else "text files"
    if total == 0 and not timed_out:
        if not candidates:
            message = f"No files match {scope}; searchable files end in {', '.join(sorted(TEXT_SUFFIXES))}."
        else:
            message = f"No matches in {searched} {scope}; try a shorter pattern, regex=true, or another path_glob."
    else:
        message = f"{total} hit(s) in {searched} file(s) searched ({scope})."
        if total > len(hits):
            message += (f" Showing the first {len(hits)} (from {len({hit.path for hit in hits})} file(s)); "
                        + hints["narrow"].format(n=MAX_HITS))
        if hits:
            message += " " + hints["read_hit"]
    if timed_out:
        message += (
            f" Stopped after the {time_budget_s:g} s time budget with {searched} of {len(candidates)} files searched, so counts are partial;"
            " narrow path_glob to search the rest."
        )
    return SourceSearch(pattern=pattern, regex=regex, case_sensitive=case_sensitive, path_glob=glob, hits=hits,
                        total_hits=total, files_searched=searched, truncated=total > len(hits) or timed_out,
                        timed_out=timed_out, message=message)
