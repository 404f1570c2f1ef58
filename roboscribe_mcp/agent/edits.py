"""Search/replace edits against the current policy file; a block that does not match shows the closest lines."""

from __future__ import annotations

import difflib

from roboscribe_mcp.errors import EditDoesNotApply

CONTEXT_LINES = 2


def closest_lines(code: str, search: str) -> str:
    """The window of `code` most like `search`, numbered, with a little context, for the model to copy exactly."""
    lines, wanted = code.splitlines(), search.strip("\n").splitlines() or [""]
    width = len(wanted)
    best, best_at = -1.0, 0
    for start in range(max(1, len(lines) - width + 1)):
        ratio = difflib.SequenceMatcher(None, "\n".join(lines[start:start + width]), "\n".join(wanted)).ratio()
        if ratio > best:
            best, best_at = ratio, start
    lo, hi = max(0, best_at - CONTEXT_LINES), min(len(lines), best_at + width + CONTEXT_LINES)
    return "\n".join(f"{n + 1:4d}| {lines[n]}" for n in range(lo, hi))


def apply_edits(code: str, edits: list[dict]) -> str:
    """Apply every block in order, or none: each `search` must occur exactly once in the file as it is by then."""
    if not edits:
        raise EditDoesNotApply("edit_policy got no edits; give a list of {search, replace} blocks")
    for i, edit in enumerate(edits, 1):
        if not isinstance(edit, dict) or not isinstance(edit.get("search", ""), str) or not isinstance(edit.get("replace", ""), str):
            raise EditDoesNotApply(f"edit {i} is not a {{search, replace}} object of two strings (no edit was made)")
        search, replace = edit.get("search", ""), edit.get("replace", "")
        if not search:
            raise EditDoesNotApply(f"edit {i} has an empty search text; quote the exact lines to replace")
        count = code.count(search)
        if count == 0:
            raise EditDoesNotApply(
                f"edit {i} does not apply: its search text is not in the current policy (no edit was made). "
                f"The closest lines are:\n{closest_lines(code, search)}\n"
                "Copy the lines exactly as they are (without the line numbers) and try again")
        if count > 1:
            raise EditDoesNotApply(f"edit {i} does not apply: its search text occurs {count} times (no edit was made); "
                                   "quote more lines around it so it occurs once")
        code = code.replace(search, replace, 1)
    return code


def unified_diff(before: str, after: str, label_a: str = "before", label_b: str = "after") -> str:
    return "".join(difflib.unified_diff(before.splitlines(keepends=True), after.splitlines(keepends=True), label_a, label_b))
