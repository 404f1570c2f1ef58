"""The policy sandbox: an untrusted child that loads one policy file and answers observations with actions.

Run as a script (`python -I child.py CONFIG_JSON`), never imported by the trusted side, so it needs
nothing but the standard library and numpy. It confines itself before it loads the policy: it joins the
pids cgroup the trusted side made for it (a cap on its processes), sets resource limits, leaves root for
an unprivileged uid, enters new user/network/PID namespaces where the kernel allows (the policy becomes
PID 1 of its own namespace, so every process it spawns dies with it; RLIMIT_NPROC then counts only the
sandbox's own processes), then Landlock (writes only in its own folder, reads only in Python's install
tree). Then it checks its own state, and that check is what it reports as the sandbox level.
Everything it sends back is data: a JSON header and raw float64 bytes, never a pickle.
"""

from __future__ import annotations

import ctypes
import errno
import importlib.util
import io
import json
import os
import pickle
import resource
import signal
import socket
import struct
import sys
import sysconfig
import traceback

_HEADER = struct.Struct("<I")
MAX_PHASE_CHARS = 64
STDOUT_KEEP = 8192
# Whatever the worker asks, no more than this is kept per episode (EvalRequest.output_limit has the same bound).
STDOUT_KEEP_MAX = 65536
# The process cap in force, once measured: a fork refused with EAGAIN under it is that cap speaking.
PROCESS_CAP: int | None = None

_CLONE_NEWUSER = 0x10000000
_CLONE_NEWNET = 0x40000000
_CLONE_NEWPID = 0x20000000
_PR_SET_NO_NEW_PRIVS = 38
_PR_SET_PDEATHSIG = 1
_PR_SET_DUMPABLE = 4
# The uid a sandbox started as root runs under (nobody): root is exempt from RLIMIT_NPROC, and owns files.
_SANDBOX_UID = 65534
# An address that is never local (TEST-NET-1): connecting a UDP socket to it needs only a route.
_PROBE_ADDRESS = ("192.0.2.1", 9)
_SYS_LANDLOCK_CREATE_RULESET = 444
_SYS_LANDLOCK_ADD_RULE = 445
_SYS_LANDLOCK_RESTRICT_SELF = 446
_LANDLOCK_RULE_PATH_BENEATH = 1
# Access rights of Landlock ABI 1-3 (execute, write, read file, read dir, remove, make, refer, truncate).
_FS_EXECUTE = 1 << 0
_FS_WRITE_FILE = 1 << 1
_FS_READ_FILE = 1 << 2
_FS_READ_DIR = 1 << 3
_FS_WRITE_ALL = sum(1 << i for i in (1, 4, 5, 6, 7, 8, 9, 10, 11, 12))
_FS_REFER = 1 << 13
_FS_TRUNCATE = 1 << 14
_FS_READ_ALL = _FS_EXECUTE | _FS_READ_FILE | _FS_READ_DIR


class BoundedOutput(io.TextIOBase):
    """Stands in for stdout/stderr: keeps the first `limit` characters (STDOUT_KEEP unless the worker says) and counts the rest."""

    def __init__(self) -> None:
        self.limit = STDOUT_KEEP
        self.kept: list[str] = []
        self.kept_chars = 0
        self.total_chars = 0

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        n = len(text)
        self.total_chars += n
        room = self.limit - self.kept_chars
        if room > 0:
            piece = text[:room]
            self.kept.append(piece)
            self.kept_chars += len(piece)
        return n

    def take(self) -> dict:
        out = {"text": "".join(self.kept), "chars": self.total_chars}
        self.kept, self.kept_chars, self.total_chars = [], 0, 0
        return out


class Channel:
    """Length-prefixed frames over two pipe fds; a step's observation arrives as one flat float64 buffer."""

    def __init__(self, rfd: int, wfd: int) -> None:
        self.rfd, self.wfd = rfd, wfd
        self.inbox = bytearray()
        self.layout: list[tuple[str, object, tuple, int, int]] = []

    def forget(self) -> None:
        """In a forked copy of the sandbox: close the pipes, so only the original answers the worker."""
        for fd in (self.rfd, self.wfd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.rfd = self.wfd = -1

    def _take(self, n: int) -> bytes:
        while len(self.inbox) < n:
            chunk = os.read(self.rfd, 1 << 16)
            if not chunk:
                raise EOFError
            self.inbox += chunk
        data = bytes(self.inbox[:n])
        del self.inbox[:n]
        return data

    def recv(self):
        while True:
            (size,) = _HEADER.unpack(self._take(_HEADER.size))
            body = self._take(size)
            if body[:1] == b"S":
                return ("step", self._observation(body))
            # The worker is trusted: its other messages may be pickles.
            message = pickle.loads(body[1:])
            if message[0] != "layout":
                return message
            self._set_layout(message[1])

    def _set_layout(self, layout) -> None:
        import numpy as np

        self.layout, start = [], 0
        for name, dtype, shape in layout:
            size = int(np.prod(shape, dtype=np.int64))
            self.layout.append((name, np.dtype(dtype), tuple(shape), start, start + size))
            start += size

    def _observation(self, body: bytes) -> dict:
        import numpy as np

        # One writable copy per step: the policy may change its arrays in place or keep them.
        flat = np.frombuffer(body, dtype=np.float64, offset=1).copy()
        obs = {}
        for name, dtype, shape, start, stop in self.layout:
            value = flat[start:stop].reshape(shape)
            obs[name] = value if dtype == np.float64 else value.astype(dtype)
        return obs

    def send(self, header: dict, payload: bytes = b"") -> None:
        head = json.dumps(header).encode()
        frame = _HEADER.pack(len(head)) + head + _HEADER.pack(len(payload)) + payload
        view = memoryview(frame)
        while view:
            written = os.write(self.wfd, view)
            view = view[written:]


def apply_limits(limits: dict) -> list[str]:
    applied = []
    table = {
        "address_space_bytes": resource.RLIMIT_AS,
        "cpu_seconds": resource.RLIMIT_CPU,
        "file_size_bytes": resource.RLIMIT_FSIZE,
        "open_files": resource.RLIMIT_NOFILE,
    }
    for key, which in table.items():
        value = limits.get(key)
        if value:
            resource.setrlimit(which, (int(value), int(value)))
            # Reported only when the kernel reads back what was asked.
            if resource.getrlimit(which) == (int(value), int(value)):
                applied.append(key)
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    # A file past the size limit should fail the write (OSError), not kill the process with SIGXFSZ.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    return applied


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def _write_proc(path: str, text: str) -> None:
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def join_cgroup(folder: str) -> None:
    """Move this process into the cgroup that caps its processes, before anything could fork."""
    try:
        _write_proc(os.path.join(folder, "cgroup.procs"), str(os.getpid()))
    except OSError:
        pass


def _can_leave_root(read_roots: list[str]) -> bool:
    """Whether `nobody` could still read Python and make a user namespace (tried in a throwaway child)."""
    pid = os.fork()
    if pid == 0:
        try:
            os.setgroups([])
            os.setresgid(_SANDBOX_UID, _SANDBOX_UID, _SANDBOX_UID)
            os.setresuid(_SANDBOX_UID, _SANDBOX_UID, _SANDBOX_UID)
            # A Python installed in root's home (pyenv) is out of nobody's reach: then stay root.
            readable = all(os.access(root, os.R_OK) for root in read_roots)
            os._exit(0 if readable and _libc().unshare(_CLONE_NEWUSER) == 0 else 1)
        except BaseException:
            os._exit(1)
    _, status = os.waitpid(pid, 0)
    return os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0


def enter_namespaces(workdir: str, read_roots: list[str]) -> list[str]:
    """New user, network and PID namespaces, as far as the kernel lets us; returns what the call accepted.

    Started as root, the sandbox first becomes `nobody` (owning its folder) if that uid can still make a
    user namespace and read Python; otherwise it stays root (the pids cgroup then is the only process cap).
    """
    libc = _libc()
    if os.getuid() == 0 and _can_leave_root(read_roots):
        os.chown(workdir, _SANDBOX_UID, _SANDBOX_UID)
        os.setgroups([])
        os.setresgid(_SANDBOX_UID, _SANDBOX_UID, _SANDBOX_UID)
        os.setresuid(_SANDBOX_UID, _SANDBOX_UID, _SANDBOX_UID)
        # Changing uid made the process undumpable, which hands /proc/self (and its uid_map) to root.
        libc.prctl(_PR_SET_DUMPABLE, 1, 0, 0, 0)
    uid, gid = os.getuid(), os.getgid()
    if libc.unshare(_CLONE_NEWUSER | _CLONE_NEWNET | _CLONE_NEWPID) == 0:
        try:
            _write_proc("/proc/self/setgroups", "deny")
            _write_proc("/proc/self/uid_map", f"{uid} {uid} 1")
            _write_proc("/proc/self/gid_map", f"{gid} {gid} 1")
        except OSError:
            pass
        return ["user", "network", "pid"]
    done = []
    for flag, name in ((_CLONE_NEWNET, "network"), (_CLONE_NEWPID, "pid")):
        if libc.unshare(flag) == 0:
            done.append(name)
    return done


def _namespace_ids() -> dict[str, str]:
    ids = {}
    for name, link in (("user", "user"), ("network", "net"), ("pid", "pid")):
        try:
            ids[name] = os.readlink(f"/proc/self/ns/{link}")
        except OSError:
            pass
    return ids


def _outside_uid() -> int | None:
    """This process's uid as the initial user namespace sees it, from its own uid map."""
    try:
        with open("/proc/self/uid_map", encoding="utf-8") as handle:
            inside, outside, _ = handle.readline().split()
    except (OSError, ValueError):
        return None
    return int(outside) + os.getuid() - int(inside)


def process_cap(initial_user_ns: str, cgroup: str | None) -> dict:
    """The cap on this sandbox's processes that the kernel enforces, read back from the kernel's own state.

    The trusted side found and made the pids cgroup (`cgroup`); here it is only verified: this process is in it,
    and its pids.max is a number.
    """
    caps = {}
    if cgroup:
        try:
            with open(os.path.join(cgroup, "cgroup.procs"), encoding="utf-8") as handle:
                members = handle.read().split()
            with open(os.path.join(cgroup, "pids.max"), encoding="utf-8") as handle:
                value = handle.read().strip()
        except OSError:
            members, value = [], ""
        if str(os.getpid()) in members and value.isdigit():
            caps["pids-cgroup"] = int(value)
    # RLIMIT_NPROC binds only a uid other than the initial root, and counts only this sandbox's processes
    # when it is applied inside the sandbox's own user namespace.
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    own_user_ns = _namespace_ids().get("user") not in (None, initial_user_ns)
    if soft != resource.RLIM_INFINITY and own_user_ns and _outside_uid() not in (None, 0):
        caps["rlimit-nproc"] = int(soft)
    return {"cap": min(caps.values()) if caps else None, "by": sorted(caps)}


def become_pid_one() -> None:
    """Fork so the policy runs as PID 1 of the new PID namespace; this parent only relays its exit."""
    pid = os.fork()
    if pid == 0:
        _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        return
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda signum, frame: os.kill(pid, signal.SIGKILL))
    while True:
        try:
            _, status = os.waitpid(pid, 0)
            break
        except ChildProcessError:
            os._exit(1)
        except InterruptedError:
            continue
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        signal.signal(sig, signal.SIG_DFL)
        os.kill(os.getpid(), sig)
    os._exit(os.WEXITSTATUS(status) if os.WIFEXITED(status) else 1)


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64)]


class _PathBeneathAttr(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


def enter_landlock(workdir: str, read_roots: list[str]) -> str:
    """Writes only beneath `workdir`; reads only beneath `read_roots`. Returns the level in force."""
    libc = _libc()
    libc.syscall.restype = ctypes.c_long
    abi = libc.syscall(_SYS_LANDLOCK_CREATE_RULESET, None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    if abi < 1:
        return "none"
    handled = _FS_READ_ALL | _FS_WRITE_ALL | _FS_WRITE_FILE
    if abi >= 2:
        handled |= _FS_REFER
    if abi >= 3:
        handled |= _FS_TRUNCATE
    attr = _RulesetAttr(handled)
    ruleset = libc.syscall(_SYS_LANDLOCK_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(ctypes.sizeof(attr)), ctypes.c_uint32(0))
    if ruleset < 0:
        return "none"

    def allow(path: str, access: int) -> None:
        try:
            fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
        except OSError:
            return
        if not os.path.isdir(path):
            access &= _FS_EXECUTE | _FS_WRITE_FILE | _FS_READ_FILE | (_FS_TRUNCATE if abi >= 3 else 0)
        rule = _PathBeneathAttr(access, fd)
        libc.syscall(_SYS_LANDLOCK_ADD_RULE, ctypes.c_int(ruleset), ctypes.c_int(_LANDLOCK_RULE_PATH_BENEATH), ctypes.byref(rule), ctypes.c_uint32(0))
        os.close(fd)

    for root in read_roots:
        allow(root, _FS_READ_ALL)
    allow(workdir, handled)
    allow("/dev/null", _FS_READ_FILE | _FS_WRITE_FILE)
    if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        os.close(ruleset)
        return "none"
    ok = libc.syscall(_SYS_LANDLOCK_RESTRICT_SELF, ctypes.c_int(ruleset), ctypes.c_uint32(0)) == 0
    os.close(ruleset)
    return f"landlock-abi{abi}" if ok else "none"


def python_read_roots() -> list[str]:
    roots = {sys.prefix, sys.base_prefix, sys.exec_prefix, os.path.dirname(os.path.realpath(sys.executable))}
    for key in ("stdlib", "platstdlib", "purelib", "platlib", "include"):
        path = sysconfig.get_paths().get(key)
        if path:
            roots.add(path)
    roots.update(p for p in sys.path if p and os.path.isdir(p))
    roots.update({"/usr/lib", "/usr/local/lib", "/lib", "/lib64", "/usr/lib64", "/usr/share/zoneinfo", "/etc/ld.so.cache", "/proc/self", "/proc/cpuinfo", "/sys/devices/system/cpu", "/dev/urandom"})
    return sorted(os.path.realpath(r) for r in roots if os.path.exists(r))


def network_reachable() -> bool:
    """Whether a route leads off this machine: a UDP connect sends nothing but needs one."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(_PROBE_ADDRESS)
    except OSError:
        return False
    return True


def write_outside_refused(workdir: str) -> bool:
    """Whether creating a file next to (not inside) the sandbox folder is refused."""
    probe = os.path.join(os.path.dirname(workdir), f".roboscribe-probe-{os.getpid()}-{os.urandom(4).hex()}")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError:
        return True
    os.close(fd)
    os.unlink(probe)
    return False


def check_own_state(config: dict, rlimits: list[str], entered: dict[str, str], landlock: str, processes: dict) -> dict:
    """What this process can observe of its own confinement; this, not what was attempted, is reported."""
    now = _namespace_ids()
    namespaces = [name for name in ("user", "network", "pid") if name in now and now[name] != entered.get(name)]
    allowed = set(config.get("env_allowed", []))
    unexpected = sorted(name for name in os.environ if name not in allowed)
    return {
        "separate_process": bool(config.get("parent_pid")) and os.getpid() != config["parent_pid"],
        "rlimits": rlimits,
        "namespaces": namespaces,
        "pid_one": os.getpid() == 1,
        "network": "open" if network_reachable() else "none",
        "filesystem": landlock if write_outside_refused(config["workdir"]) else "none",
        "env_scrubbed": not unexpected,
        "env_unexpected": unexpected[:20],
        "processes": processes,
    }


def policy_error(exc: BaseException, policy_path: str, where: str) -> dict:
    """The evidence for an exception raised by policy code: type, message, the policy line it came from."""
    line = None
    for frame, lineno in traceback.walk_tb(exc.__traceback__):
        if os.path.realpath(frame.f_code.co_filename) == policy_path:
            line = lineno
    kind = "exception"
    if isinstance(exc, MemoryError):
        kind = "memory_limit"
    elif isinstance(exc, BlockingIOError) and exc.errno == errno.EAGAIN and PROCESS_CAP:
        kind = "process_limit"
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return {
        "t": "error",
        "kind": kind,
        "where": where,
        "type": type(exc).__name__,
        "message": str(exc)[:2000],
        "line": line,
        "traceback": text[-4000:],
        "process_cap": PROCESS_CAP,
    }


def load_policy(path: str):
    spec = importlib.util.spec_from_file_location("policy", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["policy"] = module
    spec.loader.exec_module(module)
    target = module
    policy_class = getattr(module, "Policy", None)
    if not callable(getattr(module, "get_action", None)) and isinstance(policy_class, type):
        target = policy_class()
    if not callable(getattr(target, "get_action", None)):
        raise AttributeError("the policy file defines neither get_action(obs) nor a class Policy with get_action(obs)")
    return module, target


def read_phase(module, target) -> str | None:
    phase = getattr(target, "PHASE", None)
    if phase is None and target is not module:
        phase = getattr(module, "PHASE", None)
    if phase is None:
        return None
    try:
        return str(phase)[:MAX_PHASE_CHARS]
    except Exception:
        return "<unprintable PHASE>"


def serve(chan: Channel, config: dict, levels: dict, output: BoundedOutput) -> None:
    import numpy as np

    # Started ahead of time and confined already: wait here until the worker names the policy to load.
    chan.send({"t": "idle"})
    try:
        message = chan.recv()
    except EOFError:
        return
    if message[0] != "load":
        return
    if len(message) > 2:
        output.limit = min(max(int(message[2]), 0), STDOUT_KEEP_MAX)
    policy_path = os.path.realpath(os.path.join(config["workdir"], os.path.basename(str(message[1]))))
    try:
        module, target = load_policy(policy_path)
        extra = getattr(module, "EXTRA_OBS", None) or getattr(target, "EXTRA_OBS", None) or []
        if isinstance(extra, str) or not all(isinstance(name, str) for name in extra):
            raise TypeError("EXTRA_OBS must be a list of scene-fact names (strings)")
        extra = [str(name)[:100] for name in list(extra)[:64]]
    except BaseException as exc:  # the policy's own failure at import is evidence, whatever it is
        chan.send(policy_error(exc, policy_path, "import") | {"output": output.take()})
        return
    reset = getattr(target, "reset", None)
    chan.send({"t": "ready", "extra_obs": extra, "levels": levels, "output": output.take()})
    while True:
        try:
            message = chan.recv()
        except EOFError:
            return
        op = message[0]
        if op == "close":
            return
        if op == "output":
            chan.send({"t": "output", "output": output.take()})
            continue
        if op == "reset":
            try:
                if callable(reset):
                    reset()
            except BaseException as exc:
                chan.send(policy_error(exc, policy_path, "reset"))
                continue
            chan.send({"t": "reset_ok", "phase": read_phase(module, target)})
            continue
        try:
            action = target.get_action(message[1])
        except BaseException as exc:
            chan.send(policy_error(exc, policy_path, "get_action"))
            continue
        try:
            array = np.asarray(action, dtype=np.float64).ravel()
        except BaseException as exc:
            chan.send({"t": "error", "kind": "invalid_action", "where": "get_action", "type": type(exc).__name__,
                       "message": f"get_action returned {type(action).__name__}, which is not convertible to a float array: {exc}"[:2000],
                       "line": None, "traceback": ""})
            continue
        chan.send({"t": "action", "n": int(array.size), "phase": read_phase(module, target)}, array[:4096].tobytes())


def main() -> None:
    global PROCESS_CAP
    config = json.loads(sys.argv[1])
    if config.get("cgroup"):
        join_cgroup(config["cgroup"])
    entered = _namespace_ids()
    chan = Channel(config["rfd"], config["wfd"])
    output = BoundedOutput()
    sys.stdout = sys.stderr = output
    rlimits = apply_limits(config.get("limits", {}))
    read_roots = python_read_roots()
    namespaces = enter_namespaces(config["workdir"], read_roots)
    if "user" in namespaces:
        cap = int(config.get("limits", {}).get("processes") or 0)
        if cap:
            resource.setrlimit(resource.RLIMIT_NPROC, (cap, cap))
    if "pid" in namespaces:
        become_pid_one()
    os.chdir(config["workdir"])
    processes = process_cap(entered.get("user", ""), config.get("cgroup"))
    PROCESS_CAP = processes["cap"]
    landlock = enter_landlock(config["workdir"], read_roots)
    levels = check_own_state(config, rlimits, entered, landlock, processes)
    # A process the policy forks must not speak for it on the protocol pipes.
    os.register_at_fork(after_in_child=chan.forget)
    serve(chan, config, levels, output)


if __name__ == "__main__":
    main()
