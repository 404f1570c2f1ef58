"""Contracts for reading and searching robosuite's installed source."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

SourceKind = Literal["file", "module", "class", "function", "assignment"]


class SourceChunk(BaseModel):
    """A numbered slice of one robosuite source file: a whole object, or one page of a file."""

    model_config = ConfigDict(frozen=True)

    target: str = Field(description="what was asked for, as given")
    path: str = Field(description="file path relative to the robosuite package root, e.g. 'environments/manipulation/door.py'")
    kind: SourceKind = Field(description="what the target named: a file, a module, a class, a function or method, or an assignment")
    qualified_name: str | None = Field(
        None,
        description="dotted name where the object is actually defined (differs from the target when it was re-exported or inherited)",
    )
    object_start_line: int | None = Field(None, ge=1, description="first line of the whole object, decorators included")
    object_end_line: int | None = Field(None, ge=1, description="last line of the whole object")
    start_line: int = Field(ge=1, description="first line shown, 1-based")
    end_line: int = Field(ge=0, description="last line shown, inclusive (0 only for an empty file)")
    total_lines: int = Field(ge=0, description="number of lines in the file")
    text: str = Field(description="the lines shown, each prefixed with its line number and '| '")
    truncated: bool = Field(description="True when the object or file goes on past end_line")
    next_start_line: int | None = Field(None, ge=1, description="start_line to pass to read the next page, when truncated")
    message: str = Field(description="one line saying what is shown and how to get more")


class SourceHit(BaseModel):
    """One matching line in a search."""

    model_config = ConfigDict(frozen=True)

    path: str = Field(description="file path relative to the robosuite package root")
    line: int = Field(ge=1, description="1-based line number of the match")
    text: str = Field(description="the matching line, trimmed to 300 characters")
    before: list[str] = Field(default_factory=list, description="context lines just above the match, numbered")
    after: list[str] = Field(default_factory=list, description="context lines just below the match, numbered")


class SourceSearch(BaseModel):
    """The result of a text or regex search across robosuite's source tree."""

    model_config = ConfigDict(frozen=True)

    pattern: str
    regex: bool
    case_sensitive: bool
    path_glob: str | None
    hits: list[SourceHit] = Field(description="the first max_hits matches, in path then line order")
    total_hits: int = Field(ge=0, description="matches found in all searched files (a lower bound when timed_out)")
    files_searched: int = Field(ge=0)
    truncated: bool = Field(description="True when more matches exist than are listed in hits")
    timed_out: bool = Field(description="True when the search stopped at its time budget before covering every file")
    message: str = Field(description="one line summarising the result and what to do next")


class SourceEntry(BaseModel):
    """One file or folder in a listing of robosuite's package directory."""

    model_config = ConfigDict(frozen=True)

    path: str = Field(description="path relative to the robosuite package root; a folder's ends in '/'")
    kind: Literal["file", "directory"]
    size_bytes: int | None = Field(None, ge=0, description="a file's size")
    entries: int | None = Field(None, ge=0, description="a folder's number of files and folders directly inside it")
    readable: bool = Field(False, description="True for a text file read_robosuite_source serves (and searches)")


class SourceListing(BaseModel):
    """One page of the files and folders in a robosuite folder."""

    model_config = ConfigDict(frozen=True)

    folder: str = Field(description="the folder listed, relative to the package root ('' for the root)")
    recursive: bool = Field(description="True when every file below the folder is listed, not only its direct entries")
    entries: list[SourceEntry] = Field(description="this page's entries, in path order")
    total_entries: int = Field(ge=0, description="entries in the whole listing, over every page")
    start: int = Field(ge=1, description="1-based position of the first entry shown")
    next_start: int | None = Field(None, ge=1, description="start to pass for the next page, when truncated")
    truncated: bool = Field(description="True when entries follow this page")
    message: str = Field(description="one line saying what is shown and what to do next")
