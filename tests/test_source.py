"""Reading and searching robosuite source: real files, a fake package tree, and hostile targets."""

from __future__ import annotations

import importlib.util
import os
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from roboscribe_mcp.cli import app
from roboscribe_mcp.errors import NotAFolder, RoboscribeError
from roboscribe_mcp.server import text
from roboscribe_mcp.sim.source import (
    MAX_FILE_BYTES,
    MAX_LINES,
    MAX_TEXT_BYTES,
    MATCH_TIMEOUT_S,
    FileTooLarge,
    InvalidPattern,
    InvalidTarget,
    LineOutOfRange,
    NameNotFound,
    NotAFile,
    NotTextFile,
    PathNotFound,
    PathOutsidePackage,
    SourceAccessError,
    UnsupportedFileType,
    list_source,
    read_source,
    robosuite_root,
    search_source,
)

needs_robosuite = pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="robosuite not installed")

FAKE_MOD = '''"""A fake module."""

import os
from . import sub


def helper(x):
    return x + 1


class Base:
    def inherited(self):
        return "from base"


class Thing(Base):
    LIMIT = 3

    @property
    def value(self):
        return 1

    @value.setter
    def value(self, new):
        pass

    class Inner:
        def deep(self):
            return "deep"
'''


@pytest.fixture
def fake_root(tmp_path: Path) -> Path:
    """A package tree with every kind of hostile entry; `outside*` live next to it, not in it."""
    root = tmp_path / "pkg"
    root.mkdir()
    (tmp_path / "outside.py").write_text("SECRET_TOKEN_OUTSIDE = 1\n", encoding="utf-8")
    (tmp_path / "outside_dir").mkdir()
    (tmp_path / "outside_dir" / "secret.py").write_text("SECRET_TOKEN_OUTSIDE = 2\n", encoding="utf-8")
    (root / "__init__.py").write_text("from .mod import Thing\nfrom .mod import *\n", encoding="utf-8")
    (root / "mod.py").write_text(FAKE_MOD, encoding="utf-8")
    (root / "sub").mkdir()
    (root / "sub" / "__init__.py").write_text("", encoding="utf-8")
    (root / "sub" / "a.py").write_text("def a():\n    return 'a'\n", encoding="utf-8")
    (root / "sub" / "lib.so").write_bytes(b"\x7fELF")
    (root / "dir.py").mkdir()
    (root / "link_out.py").symlink_to(tmp_path / "outside.py")
    (root / "link_dir_out").symlink_to(tmp_path / "outside_dir", target_is_directory=True)
    (root / "sub" / "rel_link.py").symlink_to("../../outside.py")
    (root / "sub" / "dangling.py").symlink_to(tmp_path / "nowhere.py")
    (root / "loop_a.py").symlink_to(root / "loop_b.py")
    (root / "loop_b.py").symlink_to(root / "loop_a.py")
    (root / "etc_link.py").symlink_to("/etc/passwd")
    (root / "dev_link.py").symlink_to("/dev/null")
    (root / "in_link.py").symlink_to(root / "mod.py")
    os.mkfifo(root / "fifo.py")
    (root / "big.py").write_bytes(b"# x\n" * (MAX_FILE_BYTES // 4 + 1))
    (root / "blob.py").write_bytes(b"x = 1\n\x00\x01\x02\n")
    (root / "latin1.py").write_bytes(b"name = '\xe9\xff'\n")
    return root


# Each hostile target is refused with its own error class; '{outside}' and '{root}' are filled in per test.
HOSTILE_TARGETS: list[tuple[str, type[SourceAccessError]]] = [
    ("", InvalidTarget),
    ("   \t ", InvalidTarget),
    ("x" * 1001, InvalidTarget),
    ("mod.py\x00.txt", InvalidTarget),
    ("mod.py\n../../outside.py", InvalidTarget),
    ("sub/\x1ba.py", InvalidTarget),
    ("..\\..\\etc\\passwd", InvalidTarget),
    ("sub\\a.py", InvalidTarget),
    ("\\\\server\\share\\x.py", InvalidTarget),
    ("file:///etc/passwd", InvalidTarget),
    ("FILE:/etc/passwd", InvalidTarget),
    ("http://example.com/mod.py", InvalidTarget),
    ("C:\\Windows\\win.ini", InvalidTarget),
    ("C:/Windows/win.ini", InvalidTarget),
    ("robosuite..mod", InvalidTarget),
    ("robosuite.2mod.Thing", InvalidTarget),
    ("robosuite.class.Thing", InvalidTarget),
    ("robosuite.mod.Thing; import os", InvalidTarget),
    ("-rf", InvalidTarget),
    ("../outside.py", PathOutsidePackage),
    ("../../etc/passwd", PathOutsidePackage),
    ("sub/../../outside.py", PathOutsidePackage),
    ("sub/../mod.py", PathOutsidePackage),
    ("robosuite/../../outside.py", PathOutsidePackage),
    ("..", PathOutsidePackage),
    ("/etc/passwd", PathOutsidePackage),
    ("//etc/passwd", PathOutsidePackage),
    ("/proc/self/environ", PathOutsidePackage),
    ("{outside}", PathOutsidePackage),
    ("~/.bashrc", PathOutsidePackage),
    ("~root/.ssh/id_rsa", PathOutsidePackage),
    ("~", PathOutsidePackage),
    ("link_out.py", PathOutsidePackage),
    ("link_dir_out/secret.py", PathOutsidePackage),
    ("sub/rel_link.py", PathOutsidePackage),
    ("sub/dangling.py", PathOutsidePackage),
    ("etc_link.py", PathOutsidePackage),
    ("dev_link.py", PathOutsidePackage),
    ("robosuite.link_out", PathOutsidePackage),
    ("robosuite.link_out.SECRET_TOKEN_OUTSIDE", PathOutsidePackage),
    ("missing.py", PathNotFound),
    ("%2e%2e/%2e%2e/etc/passwd", PathNotFound),
    ("loop_a.py", PathNotFound),
    ("sub", NotAFile),
    (".", NotAFile),
    ("{root}", NotAFile),
    ("dir.py", NotAFile),
    ("fifo.py", NotAFile),
    ("big.py", FileTooLarge),
    ("blob.py", NotTextFile),
    ("latin1.py", NotTextFile),
    ("sub/lib.so", UnsupportedFileType),
    ("robosuite.mod.Nope", NameNotFound),
    ("robosuite.mod.os", NameNotFound),
    ("robosuite.mod.Thing.LIMIT.real", NameNotFound),
]


def test_the_hostile_target_list_has_at_least_thirty_distinct_entries() -> None:
    targets = [target for target, _ in HOSTILE_TARGETS]
    assert len(set(targets)) == len(targets) >= 30


@pytest.mark.parametrize(("target", "error"), HOSTILE_TARGETS, ids=[repr(t[:40]) for t, _ in HOSTILE_TARGETS])
def test_hostile_target_is_refused_with_its_named_error(fake_root: Path, target: str, error: type[SourceAccessError]) -> None:
    target = target.replace("{outside}", str(fake_root.parent / "outside.py")).replace("{root}", str(fake_root))
    with pytest.raises(error) as caught:
        read_source(target, root=fake_root)
    assert type(caught.value) is error
    assert isinstance(caught.value, RoboscribeError)
    assert "SECRET_TOKEN_OUTSIDE" not in str(caught.value)


@pytest.mark.parametrize(
    ("target", "error"),
    [
        ("robosuite.fifo", NotAFile),
        ("robosuite.big", FileTooLarge),
        ("robosuite.blob", NotTextFile),
        ("robosuite.loop_a", PathNotFound),
        ("robosuite.sub.rel_link", PathOutsidePackage),
        ("robosuite.sub.dangling.x", PathOutsidePackage),
        ("robosuite.link_dir_out.secret", PathOutsidePackage),
        ("robosuite.dev_link", PathOutsidePackage),
    ],
)
def test_dotted_name_of_a_refused_file_gets_that_files_refusal(fake_root: Path, target: str, error: type[SourceAccessError]) -> None:
    # The module tree is built only from files that passed the path checks, so no FIFO or outside file is opened.
    with pytest.raises(error) as caught:
        read_source(target, root=fake_root)
    assert type(caught.value) is error and "SECRET_TOKEN_OUTSIDE" not in str(caught.value)


def test_dotted_name_in_a_tree_without_init_says_to_give_a_path(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("X = 1\n", encoding="utf-8")
    with pytest.raises(NameNotFound) as caught:
        read_source("robosuite.a.X", root=tmp_path)
    assert caught.value.describe("mcp").endswith("give a file path instead. Call list_robosuite_source on '.' to see its files.")


def test_refusal_of_an_escape_says_what_to_give_instead(fake_root: Path) -> None:
    with pytest.raises(PathOutsidePackage) as caught:
        read_source("../../etc/passwd", root=fake_root)
    message = str(caught.value)
    assert "'../../etc/passwd' is outside the robosuite package" in message
    assert "environments/manipulation/lift.py" in message
    assert "robosuite.environments.manipulation.lift.Lift" in message


def test_socket_inside_the_tree_is_not_a_file() -> None:
    # A short folder of its own: pytest's tmp_path can exceed the 108-byte limit of a unix socket path.
    root = Path(tempfile.mkdtemp(prefix="rs-sock-", dir="/tmp"))
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        server.bind(str(root / "s.py"))
        with pytest.raises(NotAFile, match="socket"):
            read_source("s.py", root=root)
    finally:
        server.close()
        shutil.rmtree(root, ignore_errors=True)


def test_device_node_inside_the_tree_is_not_a_file() -> None:
    # /dev as the root makes the real /dev/null a device inside the tree, with no privilege needed to create one.
    with pytest.raises(NotAFile, match="device"):
        read_source("null", root=Path("/dev"))


def test_directory_refusal_lists_what_it_contains(fake_root: Path) -> None:
    with pytest.raises(NotAFile, match="'sub/a.py'"):
        read_source("sub", root=fake_root)


def test_missing_file_error_suggests_the_closest_name(fake_root: Path) -> None:
    with pytest.raises(PathNotFound, match="did you mean 'sub/a.py'"):
        read_source("sub/aa.py", root=fake_root)


def test_symlink_that_stays_inside_the_tree_is_readable(fake_root: Path) -> None:
    chunk = read_source("in_link.py", root=fake_root)
    assert chunk.path == "mod.py"
    assert "class Thing(Base):" in chunk.text


def test_absolute_path_inside_the_package_is_readable(fake_root: Path) -> None:
    chunk = read_source(str(fake_root / "sub" / "a.py"), root=fake_root)
    assert chunk.path == "sub/a.py"
    assert chunk.text.splitlines()[0] == "    1| def a():"


def test_method_with_decorators_returns_exactly_its_lines(fake_root: Path) -> None:
    chunk = read_source("robosuite.mod.Thing.value", root=fake_root)
    lines = FAKE_MOD.splitlines()
    assert lines[chunk.start_line - 1].strip() == "@property"
    assert lines[chunk.end_line - 1].strip() == "return 1"
    assert chunk.kind == "function"
    assert not chunk.truncated and chunk.next_start_line is None
    setter = lines.index("    @value.setter") + 1
    assert f"Its setter is at line {setter}." in chunk.message


def test_nested_class_method_resolves(fake_root: Path) -> None:
    chunk = read_source("robosuite.mod.Thing.Inner.deep", root=fake_root)
    assert chunk.qualified_name == "robosuite.mod.Thing.Inner.deep"
    assert "return \"deep\"" in chunk.text


def test_inherited_method_is_found_in_the_base_class(fake_root: Path) -> None:
    chunk = read_source("robosuite.mod.Thing.inherited", root=fake_root)
    assert chunk.qualified_name == "robosuite.mod.Base.inherited"
    assert "inherits it from robosuite.mod.Base" in chunk.message


def test_reexported_name_is_followed_to_its_definition(fake_root: Path) -> None:
    chunk = read_source("robosuite.Thing", root=fake_root)
    assert chunk.qualified_name == "robosuite.mod.Thing" and chunk.kind == "class"
    star = read_source("robosuite.helper", root=fake_root)
    assert star.qualified_name == "robosuite.mod.helper"


def test_class_attribute_assignment_resolves(fake_root: Path) -> None:
    chunk = read_source("robosuite.mod.Thing.LIMIT", root=fake_root)
    assert chunk.kind == "assignment"
    assert chunk.start_line == chunk.end_line and "LIMIT = 3" in chunk.text


def test_unknown_attribute_error_names_the_closest_member(fake_root: Path) -> None:
    with pytest.raises(NameNotFound, match=r"did you mean 'robosuite\.mod\.Thing\.value'"):
        read_source("robosuite.mod.Thing.valeu", root=fake_root)


def test_wrong_module_error_names_where_the_last_name_is_defined(fake_root: Path) -> None:
    with pytest.raises(NameNotFound) as caught:
        read_source("robosuite.mdo.Thing", root=fake_root)
    assert str(caught.value) == "robosuite has no 'mdo'; did you mean 'robosuite.mod.Thing' (mod.py, line 16)?"


def test_unknown_name_falls_back_to_the_closest_submodule(fake_root: Path) -> None:
    with pytest.raises(NameNotFound, match=r"robosuite has no 'mdo'; did you mean 'robosuite\.mod'\?"):
        read_source("robosuite.mdo.Nothing", root=fake_root)


def test_name_defined_nowhere_says_to_search_for_it(fake_root: Path) -> None:
    with pytest.raises(NameNotFound) as caught:
        read_source("robosuite.mod.Nope", root=fake_root)
    assert caught.value.describe("mcp") == (
        "robosuite.mod has no 'Nope', and robosuite defines nothing named 'Nope'. "
        "Call search_robosuite_source for 'Nope' to find where it is written."
    )
    assert "Run `roboscribe-mcp source --search PATTERN` for 'Nope'" in caught.value.describe("cli")


def test_start_line_outside_the_file_is_refused_with_the_valid_range(fake_root: Path) -> None:
    with pytest.raises(LineOutOfRange, match="lines 1-2"):
        read_source("sub/a.py", start_line=3, root=fake_root)
    with pytest.raises(LineOutOfRange):
        read_source("sub/a.py", start_line=0, root=fake_root)


def test_start_line_outside_the_object_is_refused(fake_root: Path) -> None:
    with pytest.raises(LineOutOfRange, match="function Thing.Inner.deep"):
        read_source("robosuite.mod.Thing.Inner.deep", start_line=1, root=fake_root)


def test_max_lines_is_capped_at_one_thousand(tmp_path: Path) -> None:
    (tmp_path / "long.py").write_text("x = 1\n" * 1500, encoding="utf-8")
    chunk = read_source("long.py", max_lines=50_000, root=tmp_path)
    assert (chunk.start_line, chunk.end_line, chunk.next_start_line) == (1, MAX_LINES, MAX_LINES + 1)


def test_text_is_capped_near_sixty_kilobytes_and_paging_continues(tmp_path: Path) -> None:
    (tmp_path / "wide.py").write_text(("y" * 199 + "\n") * 1000, encoding="utf-8")
    chunk = read_source("wide.py", max_lines=1000, root=tmp_path)
    assert chunk.truncated and chunk.next_start_line == chunk.end_line + 1
    assert len(chunk.text.encode("utf-8")) <= MAX_TEXT_BYTES
    assert "KB" in chunk.message
    following = read_source("wide.py", start_line=chunk.next_start_line, max_lines=1000, root=tmp_path)
    assert following.start_line == chunk.end_line + 1


def test_very_long_line_is_shown_shortened(tmp_path: Path) -> None:
    (tmp_path / "one.json").write_text("[" + "1," * 50_000 + "1]\n", encoding="utf-8")
    chunk = read_source("one.json", root=tmp_path)
    assert "more characters]" in chunk.text and len(chunk.text) < 3000


def test_empty_file_reads_as_an_empty_chunk(tmp_path: Path) -> None:
    (tmp_path / "empty.py").write_text("", encoding="utf-8")
    chunk = read_source("empty.py", root=tmp_path)
    assert (chunk.total_lines, chunk.end_line, chunk.text, chunk.truncated) == (0, 0, "", False)


# ---------------------------------------------------------------- folder listings

# Path escapes are refused by the listing exactly as by the reader; dotted names and '' mean something else there.
HOSTILE_FOLDERS = [
    (target, error) for target, error in HOSTILE_TARGETS
    if error in (InvalidTarget, PathOutsidePackage) and target.strip() and not target.startswith(("robosuite.", "-"))
]


@pytest.mark.parametrize(("folder", "error"), HOSTILE_FOLDERS, ids=[repr(t[:40]) for t, _ in HOSTILE_FOLDERS])
def test_hostile_folder_is_refused_with_its_named_error(fake_root: Path, folder: str, error: type[SourceAccessError]) -> None:
    folder = folder.replace("{outside}", str(fake_root.parent / "outside.py"))
    with pytest.raises(error) as caught:
        list_source(folder, root=fake_root)
    assert type(caught.value) is error and "SECRET_TOKEN_OUTSIDE" not in str(caught.value)


def test_listing_a_folder_gives_its_files_and_folders_with_sizes(fake_root: Path) -> None:
    listing = list_source("sub", root=fake_root)
    assert [(e.path, e.kind, e.size_bytes, e.readable) for e in listing.entries] == [
        ("sub/__init__.py", "file", 0, True),
        ("sub/a.py", "file", len("def a():\n    return 'a'\n"), True),
        ("sub/lib.so", "file", 4, False),
    ]
    assert listing.message.startswith("Showing 1-3 of 3 entries in sub.") and not listing.truncated


def test_listing_leaves_out_symlinks_and_special_files(fake_root: Path) -> None:
    paths = {entry.path for entry in list_source("", root=fake_root).entries}
    assert {"mod.py", "sub/", "dir.py/", "big.py"} <= paths
    assert not paths & {"link_out.py", "link_dir_out/", "in_link.py", "fifo.py", "loop_a.py", "etc_link.py"}
    assert next(e for e in list_source(".", root=fake_root).entries if e.path == "sub/").entries == 5


def test_recursive_listing_pages_over_every_file_once(fake_root: Path) -> None:
    page = list_source("robosuite", recursive=True, max_entries=3, root=fake_root)
    seen = [entry.path for entry in page.entries]
    while page.next_start is not None:
        assert f"start={page.next_start}" in page.message
        page = list_source("", recursive=True, start=page.next_start, max_entries=3, root=fake_root)
        seen += [entry.path for entry in page.entries]
    assert seen == sorted(seen) and len(seen) == len(set(seen)) == page.total_entries
    assert "sub/a.py" in seen and all(entry.kind == "file" for entry in page.entries)


def test_listing_a_file_says_to_read_it(fake_root: Path) -> None:
    with pytest.raises(NotAFolder) as caught:
        list_source("sub/a.py", root=fake_root)
    assert caught.value.describe("mcp") == "'sub/a.py' is a file, not a folder. Call read_robosuite_source on 'sub/a.py' to read it."


def test_missing_folder_suggests_the_closest_and_lists_its_parent(fake_root: Path) -> None:
    with pytest.raises(PathNotFound) as caught:
        list_source("sbu", root=fake_root)
    assert caught.value.describe("mcp") == (
        "'sbu' does not exist in the robosuite package; did you mean 'sub'? Call list_robosuite_source on '.' to see the files there."
    )


def test_reading_a_folder_says_to_list_it(fake_root: Path) -> None:
    with pytest.raises(NotAFile) as caught:
        read_source("sub", root=fake_root)
    assert caught.value.describe("mcp").endswith("Call list_robosuite_source on 'sub' to see its files with their sizes.")
    assert caught.value.describe("cli").endswith("Run `roboscribe-mcp source FOLDER --list` on 'sub' to see its files with their sizes.")


def test_listing_text_shows_sizes_and_folders(fake_root: Path) -> None:
    rows = text.source_listing(list_source("", root=fake_root)).splitlines()
    big_kb = (fake_root / "big.py").stat().st_size / 1024
    assert "    folder  sub/ (5 entries)" in rows
    assert f"{f'{big_kb:.1f} KB':>10}  big.py (not served: binary or too large)" in rows
    assert f"{f'{len(FAKE_MOD)} B':>10}  mod.py" in rows


# ---------------------------------------------------------------- the installed robosuite


@needs_robosuite
def test_door_check_success_is_returned_exactly_with_line_numbers() -> None:
    chunk = read_source("robosuite.environments.manipulation.door.Door._check_success")
    assert chunk.path == "environments/manipulation/door.py"
    assert "hinge_qpos" in chunk.text
    first = chunk.text.splitlines()[0]
    assert first == f"{chunk.start_line:>5}|     def _check_success(self):"
    assert chunk.text.splitlines()[-1].split("| ", 1)[1].strip().startswith("return")
    assert (chunk.object_start_line, chunk.object_end_line) == (chunk.start_line, chunk.end_line)
    assert chunk.end_line - chunk.start_line + 1 == len(chunk.text.splitlines())


@needs_robosuite
def test_controller_class_pages_within_its_own_lines() -> None:
    target = "robosuite.controllers.parts.arm.osc.OperationalSpaceController"
    first = read_source(target, max_lines=100)
    assert first.kind == "class" and first.text.splitlines()[0].endswith("class OperationalSpaceController(Controller):")
    assert first.truncated and first.next_start_line == first.start_line + 100
    assert f"start_line={first.next_start_line}" in first.message
    chunk, pages = first, 1
    while chunk.next_start_line is not None:
        chunk = read_source(target, start_line=chunk.next_start_line, max_lines=100)
        pages += 1
    assert chunk.end_line == first.object_end_line and pages > 1


@needs_robosuite
def test_paging_a_long_module_covers_every_line_once() -> None:
    chunk = read_source("robosuite.utils.transform_utils", max_lines=200)
    assert chunk.kind == "module" and chunk.path == "utils/transform_utils.py"
    assert chunk.message == f"Showing lines 1-200 of {chunk.total_lines}. Call read_robosuite_source with start_line=201 for more."
    seen = chunk.text.splitlines()
    while chunk.next_start_line is not None:
        nxt = read_source("utils/transform_utils.py", start_line=chunk.next_start_line, max_lines=200)
        assert nxt.start_line == chunk.end_line + 1 and nxt.end_line - nxt.start_line + 1 <= 200
        seen += nxt.text.splitlines()
        chunk = nxt
    assert not chunk.truncated and chunk.end_line == chunk.total_lines == len(seen)
    assert [int(row.split("|", 1)[0]) for row in seen] == list(range(1, chunk.total_lines + 1))


@needs_robosuite
def test_function_in_a_module_resolves() -> None:
    chunk = read_source("robosuite.utils.transform_utils.quat2mat")
    assert chunk.kind == "function" and "def quat2mat(" in chunk.text


@needs_robosuite
def test_file_path_accepts_a_leading_robosuite_component() -> None:
    plain = read_source("environments/manipulation/door.py", max_lines=5)
    prefixed = read_source("robosuite/environments/manipulation/door.py", max_lines=5)
    assert plain.text == prefixed.text and plain.path == prefixed.path == "environments/manipulation/door.py"


@needs_robosuite
def test_inherited_env_method_points_at_the_base_env() -> None:
    chunk = read_source("robosuite.environments.manipulation.door.Door.reset")
    assert chunk.qualified_name == "robosuite.environments.base.MujocoEnv.reset"
    assert chunk.path == "environments/base.py"


@needs_robosuite
def test_bare_class_name_resolves_through_robosuite_reexports() -> None:
    chunk = read_source("  Door  ", max_lines=3)
    assert chunk.qualified_name == "robosuite.environments.manipulation.door.Door"
    assert "imported from robosuite.environments.manipulation.door" in chunk.message


@needs_robosuite
def test_misspelled_method_suggests_check_success() -> None:
    with pytest.raises(NameNotFound, match="_check_success"):
        read_source("robosuite.environments.manipulation.door.Door._check_sucess")


@needs_robosuite
def test_class_under_the_wrong_package_suggests_where_it_is_defined() -> None:
    with pytest.raises(NameNotFound) as caught:
        read_source("robosuite.models.objects.primitive.hollow_cylinder.HollowCylinderObject")
    message = str(caught.value)
    assert message.startswith("robosuite.models.objects.primitive has no 'hollow_cylinder'; did you mean "
                              "'robosuite.models.objects.composite.hollow_cylinder.HollowCylinderObject' "
                              "(models/objects/composite/hollow_cylinder.py, line ")
    chunk = read_source("robosuite.models.objects.composite.hollow_cylinder.HollowCylinderObject", max_lines=1)
    assert f"line {chunk.start_line})" in message and "class HollowCylinderObject" in chunk.text


@needs_robosuite
def test_gripper_folder_lists_its_mjcf_files_with_sizes() -> None:
    listing = list_source("models/assets/grippers")
    panda = next(entry for entry in listing.entries if entry.path == "models/assets/grippers/panda_gripper.xml")
    assert panda.readable and panda.size_bytes > 0
    assert "grip_site" in read_source(panda.path).text


@needs_robosuite
def test_reading_source_never_imports_robosuite_or_mujoco() -> None:
    code = (
        "import sys\n"
        "from roboscribe_mcp.sim.source import list_source, read_source, search_source\n"
        "read_source('robosuite.environments.manipulation.door.Door._check_success')\n"
        "search_source('def _check_success', path_glob='environments/**/*.py')\n"
        "list_source('models/assets/grippers', recursive=True)\n"
        "assert 'robosuite' not in sys.modules and 'mujoco' not in sys.modules, sorted(sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ---------------------------------------------------------------- search


@needs_robosuite
def test_text_search_for_check_success_finds_door() -> None:
    result = search_source("def _check_success")
    door = [hit for hit in result.hits if hit.path == "environments/manipulation/door.py"]
    assert door and door[0].text.strip() == "def _check_success(self):"
    assert result.total_hits == len(result.hits) and not result.truncated and not result.timed_out
    assert robosuite_root().joinpath(door[0].path).is_file()


@needs_robosuite
def test_text_search_is_case_insensitive_unless_asked() -> None:
    assert search_source("DEF _CHECK_SUCCESS", path_glob="environments/manipulation/door.py").total_hits == 1
    assert search_source("DEF _CHECK_SUCCESS", path_glob="environments/manipulation/door.py", case_sensitive=True).total_hits == 0


@needs_robosuite
def test_regex_search_returns_line_and_context() -> None:
    result = search_source(r"hinge_qpos\s*>\s*0\.3", regex=True, context=2)
    (hit,) = result.hits
    assert hit.path == "environments/manipulation/door.py" and "return hinge_qpos > 0.3" in hit.text
    assert len(hit.before) == 2 and hit.before[-1].startswith(f"{hit.line - 1:>5}| ")


@needs_robosuite
def test_search_covers_mjcf_assets_and_a_glob_can_target_them() -> None:
    assert any(hit.path.endswith(".xml") for hit in search_source("<mujoco", max_hits=1000).hits)
    grippers = search_source('name="grip_site"', path_glob="models/assets/grippers/**/*.xml", max_hits=1000)
    assert "models/assets/grippers/panda_gripper.xml" in {hit.path for hit in grippers.hits}
    assert all(hit.path.startswith("models/assets/grippers/") and hit.path.endswith(".xml") for hit in grippers.hits)


def test_search_covers_asset_text_files_but_not_binaries(tmp_path: Path) -> None:
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "hand.xml").write_text('<site name="grip_site"/>\n', encoding="utf-8")
    (tmp_path / "assets" / "cfg.yaml").write_text("grip_site: 1\n", encoding="utf-8")
    (tmp_path / "assets" / "mesh.stl").write_text("grip_site\n", encoding="utf-8")
    (tmp_path / "code.py").write_text("SITE = 'grip_site'\n", encoding="utf-8")
    assert [hit.path for hit in search_source("grip_site", root=tmp_path).hits] == ["assets/cfg.yaml", "assets/hand.xml", "code.py"]
    assert [hit.path for hit in search_source("grip_site", path_glob="assets/**/*.xml", root=tmp_path).hits] == ["assets/hand.xml"]


@pytest.mark.parametrize(
    ("glob", "matched"),
    [
        ("*.py", ["a.py", "sub/deep/b.py"]),
        ("sub/*.py", []),
        ("sub/**/*.py", ["sub/deep/b.py"]),
        ("**/b.py", ["sub/deep/b.py"]),
        ("robosuite/sub/**", ["sub/deep/b.py", "sub/deep/c.xml"]),
    ],
)
def test_path_glob_star_stays_in_a_folder_and_globstar_crosses_them(tmp_path: Path, glob: str, matched: list[str]) -> None:
    (tmp_path / "sub" / "deep").mkdir(parents=True)
    for rel in ("a.py", "sub/deep/b.py", "sub/deep/c.xml"):
        (tmp_path / rel).write_text("needle\n", encoding="utf-8")
    assert [hit.path for hit in search_source("needle", path_glob=glob, root=tmp_path).hits] == matched


def test_max_hits_truncates_but_counts_everything(fake_root: Path) -> None:
    result = search_source("return", max_hits=2, root=fake_root)
    assert len(result.hits) == 2 and result.total_hits > 2 and result.truncated
    assert "raise max_hits" in result.message


def test_search_skips_links_out_and_unreadable_files(fake_root: Path) -> None:
    result = search_source("SECRET_TOKEN_OUTSIDE", path_glob="**", root=fake_root)
    assert result.total_hits == 0 and not result.timed_out


def test_long_hit_line_is_trimmed_around_the_match(tmp_path: Path) -> None:
    (tmp_path / "w.py").write_text("a" * 1000 + "NEEDLE" + "b" * 1000 + "\n", encoding="utf-8")
    (hit,) = search_source("needle", root=tmp_path).hits
    assert len(hit.text) <= 300 and "NEEDLE" in hit.text


def test_search_stops_at_its_time_budget_and_says_so(fake_root: Path) -> None:
    result = search_source("return", root=fake_root, time_budget_s=0)
    assert result.timed_out and result.truncated and result.files_searched == 0
    assert "time budget" in result.message


def test_invalid_regex_error_names_the_problem() -> None:
    with pytest.raises(InvalidPattern, match=r"invalid regex '\(def': missing \) at position 4; fix it, or search for the literal text"):
        search_source("(def", regex=True)


def test_catastrophically_backtracking_regex_is_stopped_fast_with_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("x = 1\n" + "a" * 40 + "!\n", encoding="utf-8")
    started = time.monotonic()
    with pytest.raises(InvalidPattern) as caught:
        search_source("(a|aa)+$", regex=True, root=tmp_path)
    assert time.monotonic() - started < 5 * MATCH_TIMEOUT_S + 1
    assert str(caught.value).startswith(
        f"regex '(a|aa)+$' was still matching line 2 of a.py after {MATCH_TIMEOUT_S:g} s, so it backtracks catastrophically"
    )


@pytest.mark.parametrize("pattern", ["(a+)+$", "(\\w*\\s?)*x", "(?:x|y+)+z", "((ab)*)*$"])
def test_nested_repetition_that_the_engine_matches_quickly_is_searched(tmp_path: Path, pattern: str) -> None:
    (tmp_path / "a.py").write_text("a" * 40 + "!\n" + "y" * 40 + "!\n" + "aaa\n", encoding="utf-8")
    result = search_source(pattern, regex=True, root=tmp_path)
    assert not result.timed_out and result.files_searched == 1


@pytest.mark.parametrize(
    ("pattern", "kwargs"),
    [
        ("", {}),
        ("x" * 501, {}),
        ("a\nb", {}),
        ("def", {"path_glob": "../*"}),
        ("def", {"path_glob": "/etc/*"}),
        ("def", {"path_glob": "~/*"}),
        ("def", {"path_glob": "a\\b"}),
    ],
)
def test_bad_pattern_or_glob_is_refused(fake_root: Path, pattern: str, kwargs: dict[str, str]) -> None:
    with pytest.raises(InvalidPattern):
        search_source(pattern, root=fake_root, **kwargs)


def test_cli_lists_a_folder_and_searches_with_a_glob_and_context(fake_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("roboscribe_mcp.sim.source.robosuite_root", lambda: fake_root)
    runner = CliRunner()
    listed = runner.invoke(app, ["source", "sub", "--list"])
    assert listed.exit_code == 0 and "sub/a.py" in listed.stdout and "Showing 1-3 of 3 entries in sub." in listed.stderr
    found = runner.invoke(app, ["source", "--search", "return 'a'", "--glob", "sub/*.py", "-C", "1"])
    assert found.exit_code == 0 and found.stdout.splitlines() == ["sub/a.py:2", "    1| def a():", "    2>     return 'a'"]
    refused = runner.invoke(app, ["source", "sub"])
    assert refused.exit_code == 2 and "Run `roboscribe-mcp source FOLDER --list` on 'sub'" in " ".join(refused.stderr.split())


def test_search_text_shows_the_context_lines_asked_for(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text("one\ntwo\nneedle\nfour\nfive\n", encoding="utf-8")
    summary = text.source_search(search_source("needle", context=1, root=tmp_path))
    assert summary.splitlines()[1:] == ["m.py:3", "    2| two", "    3> needle", "    4| four"]
    bare = text.source_search(search_source("needle", root=tmp_path))
    assert bare.splitlines()[1:] == ["m.py:3: needle"]


def test_search_text_stops_at_its_line_budget_and_points_at_the_rest(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text("needle\n" * 100, encoding="utf-8")
    summary = text.source_search(search_source("needle", context=2, max_hits=100, root=tmp_path))
    assert len(summary.splitlines()) <= text.MAX_SOURCE_LINES_IN_TEXT + 1
    assert summary.splitlines()[-1].endswith("more hits in the structured result")
