"""The trusted side of the policy sandbox: start it, talk to it under deadlines, kill it whole."""

from __future__ import annotations

import json
import os
import pickle
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roboscribe_mcp.errors import PolicyFailed, SandboxDied, SandboxTimeout
from roboscribe_mcp.models.eval import SandboxLevel

_HEADER = struct.Struct("<I")
_MAX_HEADER = 64 * 1024
_MAX_PAYLOAD = 4096 * 8
# Worker-to-sandbox frames start with a kind byte: a pickle (trusted side only), or a step's observation as
# one flat float64 buffer laid out by the last layout frame (names, dtypes, shapes).
_PICKLED, _FLAT_STEP = b"P", b"S"
# Observation dtypes a float64 carries exactly, so the sandbox can hand the policy its arrays as they were.
_FLAT_KINDS = {"f": 8, "b": 1, "i": 4, "u": 4}
# How long receive_action polls for the policy's reply before it blocks (see Sandbox._fill): about one
# reply's time, so most replies skip the sleep and wake-up; it yields, so it never holds the sandbox's core.
SPIN_SECONDS = 300e-6
_SANDBOX_MAIN = Path(__file__).with_name("child.py")
# Variables a policy may legitimately want; everything else (API keys, tokens) stays out of its environment.
_ENV_PASSTHROUGH = ("PATH", "LANG", "LC_ALL", "TZ", "MUJOCO_GL", "PYOPENGL_PLATFORM", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


@dataclass(frozen=True)
class SandboxLimits:
    """Resource limits for one sandbox, enforced by the kernel."""

    address_space_bytes: int = 4 * 1024**3
    cpu_seconds: int = 3600
    file_size_bytes: int = 16 * 1024**2
    open_files: int = 256
    # Processes and threads together (the kernel counts both): numpy and a policy need a handful.
    processes: int = 64


def _pids_cgroup(limit: int) -> str | None:
    """A fresh cgroup holding at most `limit` tasks, where this process may make one (root, or a delegated tree).

    The sandbox joins it before anything else, so the cap covers every process it or the policy starts.
    """
    try:
        with open("/proc/self/cgroup", encoding="utf-8") as handle:
            own = [line.rstrip("\n").split(":", 2) for line in handle]
        with open("/proc/self/mountinfo", encoding="utf-8") as handle:
            mounts = [line.split() for line in handle]
    except OSError:
        return None
    for fields in mounts:
        fstype, options = fields[fields.index("-") + 1], fields[-1].split(",")
        if fstype == "cgroup" and "pids" in options:
            path = next((p for _, ctl, p in own if "pids" in ctl.split(",")), None)
        elif fstype == "cgroup2":
            path = next((p for hid, ctl, p in own if hid == "0" and not ctl), None)
        else:
            continue
        if path is None:
            continue
        # /proc/self/cgroup names the path from the hierarchy's root; the mount may show only a subtree of it.
        root = fields[3]
        if root != "/" and (path == root or path.startswith(root + "/")):
            path = path[len(root):]
        folder = os.path.join(fields[4], path.lstrip("/"), f"roboscribe-sandbox-{uuid.uuid4().hex[:12]}")
        try:
            os.mkdir(folder, 0o755)
        except OSError:
            continue
        try:
            with open(os.path.join(folder, "pids.max"), "w", encoding="utf-8") as handle:
                handle.write(str(limit))
            return folder
        except OSError:
            # A cgroup2 tree without the pids controller enabled for its children: no cap here.
            _remove_cgroup(folder)
    return None


def _remove_cgroup(folder: str) -> None:
    """Kill whatever is still in the cgroup (processes that left the process group too), then remove it."""
    for _ in range(50):
        try:
            with open(os.path.join(folder, "cgroup.procs"), encoding="utf-8") as handle:
                pids = [int(line) for line in handle if line.strip()]
        except OSError:
            return
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        try:
            os.rmdir(folder)
            return
        except FileNotFoundError:
            return
        except OSError:
            time.sleep(0.01)


@dataclass
class Sandbox:
    """One running policy child: loaded once per evaluation, reset between episodes."""

    process: subprocess.Popen
    rfd: int
    wfd: int
    workdir: str
    cgroup: str | None = None
    extra_obs: list[str] = field(default_factory=list)
    levels: dict = field(default_factory=dict)
    output_text: str = ""
    output_chars: int = 0
    output_limit: int = 8192
    warmed: bool = False
    layout: tuple | None = None
    asked_at: float | None = None
    inbox: bytearray = field(default_factory=bytearray)

    @classmethod
    def spawn(cls, limits: SandboxLimits) -> "Sandbox":
        """Start a confined child that imports numpy and then waits for a policy (see `load`)."""
        workdir = tempfile.mkdtemp(prefix="roboscribe-sandbox-")
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        cgroup = _pids_cgroup(limits.processes)
        config = {"rfd": to_child_r, "wfd": from_child_w, "workdir": workdir, "limits": limits.__dict__, "cgroup": cgroup,
                  "parent_pid": os.getpid()}
        env = {key: os.environ[key] for key in _ENV_PASSTHROUGH if key in os.environ}
        env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", HOME=workdir, TMPDIR=workdir, PYTHONDONTWRITEBYTECODE="1",
                   NUMBA_CACHE_DIR=os.path.join(workdir, ".numba"), NUMBA_NUM_THREADS="1")
        env.setdefault("MUJOCO_GL", "egl")
        config["env_allowed"] = sorted(env)
        try:
            process = subprocess.Popen(
                [sys.executable, "-I", str(_SANDBOX_MAIN), json.dumps(config)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                pass_fds=(to_child_r, from_child_w),
                cwd=workdir,
                env=env,
                start_new_session=True,
            )
        except BaseException:
            if cgroup is not None:
                _remove_cgroup(cgroup)
            raise
        finally:
            os.close(to_child_r)
            os.close(from_child_w)
        # Non-blocking, so a read takes whatever arrived and a wait is select's alone (see _fill).
        os.set_blocking(from_child_r, False)
        return cls(process=process, rfd=from_child_r, wfd=to_child_w, workdir=workdir, cgroup=cgroup)

    def load(self, code: str, filename: str, import_timeout: float, output_limit: int = 8192) -> None:
        """Hand the waiting child its policy file and wait for the import to finish.

        The policy's printed output is kept up to `output_limit` characters per episode (and counted beyond).
        """
        self.output_limit = output_limit
        name = _safe_filename(filename)
        with open(os.path.join(self.workdir, name), "w", encoding="utf-8") as handle:
            handle.write(code)
        deadline = time.monotonic() + import_timeout
        try:
            idle = self._recv(deadline)
            if idle["t"] != "idle":
                raise self._protocol_error(f"expected idle, got {idle['t']!r}")
            self._send(("load", name, output_limit))
            ready = self._recv(deadline)
        except SandboxTimeout:
            raise SandboxTimeout(f"the policy file did not finish importing within {import_timeout:g} s (an endless loop at module level?)") from None
        self._keep_output(ready)
        if ready["t"] == "error":
            self.kill()
            raise PolicyFailed(ready)
        self.extra_obs = list(ready.get("extra_obs", []))
        self.levels = dict(ready.get("levels", {}))

    def reset(self, timeout: float) -> str | None:
        deadline = time.monotonic() + timeout
        self._drop_unread_action(deadline)
        self._send(("reset",))
        reply = self._recv(deadline)
        if reply["t"] == "error":
            raise PolicyFailed(reply)
        return reply.get("phase")

    def send_obs(self, obs: dict) -> None:
        """Ask for the policy's action for `obs`; `receive_action` collects it."""
        self._write(self._step_frame(obs))
        self.asked_at = time.monotonic()

    def receive_action(self, timeout: float) -> tuple[np.ndarray, str | None]:
        """The policy's action (float64, as returned) and its PHASE after the call, `timeout` after it was asked."""
        asked_at, self.asked_at = self.asked_at, None
        reply = self._recv(asked_at + timeout, want_payload=True, spin=SPIN_SECONDS)
        self.warmed = True
        if reply["t"] == "error":
            raise PolicyFailed(reply)
        if reply["t"] != "action":
            raise self._protocol_error(f"unexpected message {reply['t']!r}")
        return reply["payload"], reply.get("phase")

    def _drop_unread_action(self, deadline: float) -> None:
        """Read and drop the reply to an observation asked for after the episode had in fact ended."""
        if self.asked_at is not None:
            self.asked_at = None
            self._recv(deadline, want_payload=True)

    def _step_frame(self, obs: dict) -> bytes:
        """The observation as one float64 buffer (a layout frame first when its keys or shapes changed)."""
        values = list(obs.values())
        if not all(isinstance(v, np.ndarray) and v.dtype.itemsize <= _FLAT_KINDS.get(v.dtype.kind, 0) for v in values):
            return _frame(_PICKLED + pickle.dumps(("step", obs), protocol=pickle.HIGHEST_PROTOCOL))
        layout = tuple((key, v.dtype.str, v.shape) for key, v in zip(obs, values))
        prefix = b""
        if layout != self.layout:
            prefix = _frame(_PICKLED + pickle.dumps(("layout", layout), protocol=pickle.HIGHEST_PROTOCOL))
            self.layout = layout
        flat = np.concatenate([v.ravel() for v in values], dtype=np.float64) if values else np.empty(0)
        return prefix + _frame(_FLAT_STEP + flat.tobytes())

    def collect_output(self, timeout: float = 2.0) -> None:
        """Fetch what the policy printed since the last call (bounded by the sandbox)."""
        deadline = time.monotonic() + timeout
        try:
            self._drop_unread_action(deadline)
            self._send(("output",))
            self._keep_output(self._recv(deadline))
        except (SandboxDied, SandboxTimeout):
            pass

    def take_output(self) -> tuple[str, int]:
        text, chars = self.output_text, self.output_chars
        self.output_text, self.output_chars = "", 0
        return text, chars

    def alive(self) -> bool:
        return self.process.poll() is None

    def close(self) -> None:
        if self.alive():
            try:
                self._send(("close",))
                self.process.wait(timeout=1.0)
            except (SandboxDied, subprocess.TimeoutExpired, OSError):
                pass
        self.kill()

    def kill(self) -> None:
        """Kill the sandbox's whole process group (grandchildren included), reap it, remove its folder."""
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        for fd in (self.rfd, self.wfd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.rfd = self.wfd = -1
        if self.cgroup is not None:
            _remove_cgroup(self.cgroup)
            self.cgroup = None
        shutil.rmtree(self.workdir, ignore_errors=True)

    def _keep_output(self, message: dict) -> None:
        output = message.get("output")
        if isinstance(output, dict):
            room = self.output_limit - len(self.output_text)
            if room > 0:
                self.output_text += str(output.get("text", ""))[:room]
            self.output_chars += int(output.get("chars", 0))

    def _send(self, message: tuple) -> None:
        self._write(_frame(_PICKLED + pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)))

    def _write(self, frame: bytes) -> None:
        view = memoryview(frame)
        try:
            while view:
                view = view[os.write(self.wfd, view):]
        except (BrokenPipeError, OSError):
            raise self._death() from None

    def _fill(self, deadline: float, spin: float) -> None:
        """Append what the sandbox sent to the inbox; wait for it until `deadline`.

        With `spin`, poll that long first: a reply that comes within it is taken without the sleep and
        wake-up of a blocking wait, which on a VM costs more than the policy's own compute.
        """
        if spin:
            until = time.perf_counter() + spin
            while True:
                try:
                    chunk = os.read(self.rfd, 1 << 16)
                except BlockingIOError:
                    if time.perf_counter() < until:
                        # Give the core to the sandbox, should it be waiting for this one.
                        os.sched_yield()
                        continue
                    break
                if not chunk:
                    raise self._death()
                self.inbox += chunk
                return
        while True:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([self.rfd], [], [], wait)[0]:
                if not self.alive():
                    raise self._death()
                self.kill()
                raise SandboxTimeout()
            try:
                chunk = os.read(self.rfd, 1 << 16)
            except BlockingIOError:
                continue
            if not chunk:
                raise self._death()
            self.inbox += chunk
            return

    def _take(self, n: int, deadline: float, spin: float = 0.0) -> bytes:
        while len(self.inbox) < n:
            self._fill(deadline, spin)
            spin = 0.0
        data = bytes(self.inbox[:n])
        del self.inbox[:n]
        return data

    def _recv(self, deadline: float, want_payload: bool = False, spin: float = 0.0) -> dict:
        # The sandbox is untrusted: lengths are bounded, the header is JSON, the payload raw float64.
        (size,) = _HEADER.unpack(self._take(_HEADER.size, deadline, spin))
        if size > _MAX_HEADER:
            raise self._protocol_error("oversize header")
        try:
            header = json.loads(self._take(size, deadline))
        except ValueError:
            raise self._protocol_error("header is not JSON") from None
        if not isinstance(header, dict) or not isinstance(header.get("t"), str):
            raise self._protocol_error("header is not an object with a type")
        (psize,) = _HEADER.unpack(self._take(_HEADER.size, deadline))
        if psize > _MAX_PAYLOAD or psize % 8:
            raise self._protocol_error("bad payload size")
        payload = self._take(psize, deadline) if psize else b""
        if want_payload:
            header["payload"] = np.frombuffer(payload, dtype=np.float64).copy()
        phase = header.get("phase")
        if phase is not None and not isinstance(phase, str):
            header["phase"] = str(phase)[:64]
        return header

    def _protocol_error(self, what: str) -> SandboxDied:
        self.kill()
        return SandboxDied(f"the sandbox broke the protocol ({what}); was the protocol pipe written to by the policy?")

    def _death(self) -> SandboxDied:
        try:
            code = self.process.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self.kill()
            code = self.process.returncode
        self.kill()
        if code is not None and code < 0:
            name = signal.Signals(-code).name
            hint = {
                "SIGSEGV": "a segmentation fault (native code, e.g. ctypes)",
                "SIGXCPU": "its CPU-time limit",
                "SIGKILL": "SIGKILL (out of memory, or killed from outside)",
                "SIGABRT": "an abort in native code",
                "SIGBUS": "a bus error in native code",
            }.get(name, name)
            return SandboxDied(f"the policy process was killed by {hint}", signal_name=name, exit_code=None)
        return SandboxDied(f"the policy process exited with code {code} (os._exit or a fatal error in the interpreter)", exit_code=code)


def _frame(body: bytes) -> bytes:
    return _HEADER.pack(len(body)) + body


def level_from_report(levels: dict) -> SandboxLevel:
    """The sandbox level as the policy process measured it (see sandbox.child.check_own_state); unknown is off."""
    processes = levels.get("processes") if isinstance(levels.get("processes"), dict) else {}
    cap = processes.get("cap")
    network = levels.get("network")
    return SandboxLevel(
        separate_process=levels.get("separate_process") is True,
        rlimits=[str(name) for name in levels.get("rlimits", [])],
        namespaces=[str(name) for name in levels.get("namespaces", [])],
        pid_one=levels.get("pid_one") is True,
        network=network if network in ("none", "open") else "unknown",
        filesystem=str(levels.get("filesystem", "none")),
        env_scrubbed=levels.get("env_scrubbed") is True,
        process_cap=int(cap) if isinstance(cap, int) else None,
        process_cap_by=[str(name) for name in processes.get("by", [])],
    )


def level_note(level: SandboxLevel) -> str:
    """One sentence for a report's diagnosis: what confined the policy, as it measured itself."""
    cap = f"at most {level.process_cap} processes ({', '.join(level.process_cap_by)})" if level.process_cap else "no process cap"
    return (f"Sandbox: {'separate process' if level.separate_process else 'NOT a separate process'}, "
            f"limits {', '.join(level.rlimits) or 'none'}, {cap}, network {level.network}, filesystem {level.filesystem}, "
            f"namespaces {', '.join(level.namespaces) or 'none'}, environment {'scrubbed' if level.env_scrubbed else 'NOT scrubbed'}.")


def _safe_filename(filename: str) -> str:
    name = os.path.basename(filename or "policy.py")
    cleaned = "".join(ch for ch in name if ch.isalnum() or ch in "._-") or "policy.py"
    return cleaned if cleaned.endswith(".py") else cleaned + ".py"
