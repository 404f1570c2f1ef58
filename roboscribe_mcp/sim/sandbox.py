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
_SANDBOX_MAIN = Path(__file__).with_name("sandbox_main.py")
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
    warmed: bool = False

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
        return cls(process=process, rfd=from_child_r, wfd=to_child_w, workdir=workdir, cgroup=cgroup)

    def load(self, code: str, filename: str, import_timeout: float) -> None:
        """Hand the waiting child its policy file and wait for the import to finish."""
        name = _safe_filename(filename)
        with open(os.path.join(self.workdir, name), "w", encoding="utf-8") as handle:
            handle.write(code)
        deadline = time.monotonic() + import_timeout
        try:
            idle = self._recv(deadline)
            if idle["t"] != "idle":
                raise self._protocol_error(f"expected idle, got {idle['t']!r}")
            self._send(("load", name))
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
        self._send(("reset",))
        reply = self._recv(time.monotonic() + timeout)
        if reply["t"] == "error":
            raise PolicyFailed(reply)
        return reply.get("phase")

    def act(self, obs: dict, timeout: float) -> tuple[np.ndarray, str | None]:
        """The policy's action for `obs` (float64, as returned) and its PHASE after the call."""
        self._send(("step", obs))
        deadline = time.monotonic() + timeout
        reply = self._recv(deadline, want_payload=True)
        self.warmed = True
        if reply["t"] == "error":
            raise PolicyFailed(reply)
        if reply["t"] != "action":
            raise self._protocol_error(f"unexpected message {reply['t']!r}")
        return reply["payload"], reply.get("phase")

    def collect_output(self, timeout: float = 2.0) -> None:
        """Fetch what the policy printed since the last call (bounded by the sandbox)."""
        try:
            self._send(("output",))
            self._keep_output(self._recv(time.monotonic() + timeout))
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
            room = 8192 - len(self.output_text)
            if room > 0:
                self.output_text += str(output.get("text", ""))[:room]
            self.output_chars += int(output.get("chars", 0))

    def _send(self, message: tuple) -> None:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        frame = _HEADER.pack(len(data)) + data
        view = memoryview(frame)
        try:
            while view:
                view = view[os.write(self.wfd, view):]
        except (BrokenPipeError, OSError):
            raise self._death() from None

    def _read_exact(self, n: int, deadline: float) -> bytes:
        chunks, remaining = [], n
        while remaining:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([self.rfd], [], [], wait)[0]:
                if not self.alive():
                    raise self._death()
                self.kill()
                raise SandboxTimeout()
            chunk = os.read(self.rfd, min(remaining, 1 << 20))
            if not chunk:
                raise self._death()
            chunks.append(chunk)
            remaining -= len(chunk)
        return b"".join(chunks)

    def _recv(self, deadline: float, want_payload: bool = False) -> dict:
        # The sandbox is untrusted: lengths are bounded, the header is JSON, the payload raw float64.
        (size,) = _HEADER.unpack(self._read_exact(_HEADER.size, deadline))
        if size > _MAX_HEADER:
            raise self._protocol_error("oversize header")
        try:
            header = json.loads(self._read_exact(size, deadline))
        except ValueError:
            raise self._protocol_error("header is not JSON") from None
        if not isinstance(header, dict) or not isinstance(header.get("t"), str):
            raise self._protocol_error("header is not an object with a type")
        (psize,) = _HEADER.unpack(self._read_exact(_HEADER.size, deadline))
        if psize > _MAX_PAYLOAD or psize % 8:
            raise self._protocol_error("bad payload size")
        payload = self._read_exact(psize, deadline) if psize else b""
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


def level_from_report(levels: dict) -> SandboxLevel:
    """The sandbox level as the policy process measured it (see sandbox_main.check_own_state); unknown is off."""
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
