"""Run ``pinowave`` with a fault injected, or serve many runs from one warm interpreter.

    python tests/_fault_injection.py enospc-after N -- <pinowave arguments>
    python tests/_fault_injection.py serve

``enospc-after N``: the (N+1)-th write into any HDF5 dataset raises ``OSError(ENOSPC)``, as a
full disk does once HDF5 stops caching (the store writes without a raw-data chunk cache, so
the real error surfaces in the same call). Used where the machine cannot mount a small tmpfs.

``serve`` imports torch, Lightning, MLflow and pinowave once, then answers JSON requests on
stdin (``{"argv": [...], "inject": [...] or null, "cwd": ..., "stdout": FILE, "stderr": FILE,
"timeout": S, "kill": {"when": GLOB, "after": S} or null}``) by forking a child per run: a fresh process whose file descriptors 1 and 2
go to the files, that runs ``pinowave ARGV`` and exits with its status (a crash shows as a
signal, a stray exception as its traceback and status 1, as in a real run). Each answer is
one JSON line ``{"code": N, "seconds": S}`` (``code`` negative: killed by that signal;
``kill`` sends SIGKILL ``after`` seconds once a file matching ``when`` exists). A
fresh interpreter costs 10-15 s here, a fork a fraction of a second.
"""

from __future__ import annotations

import errno
import glob
import json
import os
import signal
import sys
import time
import traceback


def _install(fault: list[str]) -> None:
    if fault[0] == "enospc-after":
        _install_enospc_after(int(fault[1]))
    else:
        raise SystemExit(f"unknown fault {fault!r}")


def _install_enospc_after(allowed_writes: int) -> None:
    import h5py

    original = h5py.Dataset.__setitem__
    count = {"writes": 0}

    def setitem(self, key, value):
        count["writes"] += 1
        if count["writes"] > allowed_writes:
            raise OSError(errno.ENOSPC, f"No space left on device (injected after {allowed_writes} writes)")
        return original(self, key, value)

    def create_dataset(self, name, *args, **kwargs):  # writes its data at once when given
        if kwargs.get("data") is not None or (len(args) > 1 and args[1] is not None):
            count["writes"] += 1
            if count["writes"] > allowed_writes:
                raise OSError(errno.ENOSPC, f"No space left on device (injected after {allowed_writes} writes)")
        return original_create(self, name, *args, **kwargs)

    original_create = h5py.Group.create_dataset
    h5py.Dataset.__setitem__ = setitem
    h5py.Group.create_dataset = create_dataset


def _run(argv: list[str]) -> int:
    from pinowave.cli import main as pinowave_main

    try:
        code = pinowave_main(argv)
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except BaseException:  # what the interpreter would print and exit with
        traceback.print_exc()
        code = 1
    return int(code or 0)


def _child(request: dict) -> None:
    try:
        os.chdir(request["cwd"])
        for fd, name in ((1, "stdout"), (2, "stderr")):
            target = os.open(request[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(target, fd)
            os.close(target)
        if request.get("inject"):
            _install(request["inject"])
        code = _run(request["argv"])
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
    os._exit(code)


def serve() -> None:
    # what the commands import; loaded once so that each forked run starts warm
    import h5py  # noqa: F401
    import lightning.pytorch  # noqa: F401
    import mlflow  # noqa: F401
    import optuna  # noqa: F401
    import torch  # noqa: F401

    import pinowave.cli  # noqa: F401
    import pinowave.data.generate  # noqa: F401
    import pinowave.prediction.importing  # noqa: F401
    import pinowave.prediction.stream  # noqa: F401
    import pinowave.tuning.cli  # noqa: F401
    import pinowave.workflows.fit  # noqa: F401
    import pinowave.workflows.reconstruct  # noqa: F401

    # answers go to the pipe on a descriptor of their own; fd 1 (sys.stdout, and what each
    # child redirects to its file) points at stderr meanwhile, so nothing else reaches the pipe
    sys.stdout.flush()
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    answers.write(json.dumps({"ready": True}) + "\n")
    answers.flush()
    for line in sys.stdin:
        request = json.loads(line)
        began = time.monotonic()
        pid = os.fork()
        if pid == 0:
            _child(request)
        deadline = began + float(request.get("timeout", 300))
        kill, kill_at = request.get("kill"), None
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            now = time.monotonic()
            if kill and kill_at is None and glob.glob(kill["when"]):
                kill_at = now + float(kill["after"])
            if now > deadline or (kill_at is not None and now >= kill_at):
                os.kill(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
                break
            time.sleep(0.01)
        code = os.waitstatus_to_exitcode(status)
        answers.write(json.dumps({"code": code, "seconds": time.monotonic() - began}) + "\n")
        answers.flush()


def main(argv: list[str]) -> int:
    if argv == ["serve"]:
        serve()
        return 0
    separator = argv.index("--")
    _install(argv[:separator])
    return _run(argv[separator + 1 :])


if __name__ == "__main__":
    sys.path.insert(0, os.getcwd())
    sys.exit(main(sys.argv[1:]))
