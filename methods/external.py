"""``external``: any command that calibrates from an exported folder is a method.

The command gets the training observations as a corners-only dataset folder
(:func:`omnibench.interop.export.write_observations_folder`: ``dataset.json``
with ``q_obs``, ``corners.csv``, Kalibr's ``target.yaml``, a toolbox-style
``corners.json``; no images, since a method sees observations only) and
writes, into its output folder, one calibration file: an OpenCV FileStorage
YAML (omnidir or fisheye keys), a Kalibr camchain or an OCamCalib calib_results.txt (read by
:func:`omnibench.interop.calibio.read_calibration`).

Placeholders in ``command`` (substituted shell-quoted): ``{input}`` (the
folder), ``{output}`` (the folder to write into), ``{python}`` (this
interpreter), ``{image_width}``, ``{image_height}``. A string runs through
``/bin/sh -c``; a list runs as it is (each item substituted). The command's
working directory is ``{output}``. A non-zero exit status, a missing or
unreadable calibration file or a run past ``timeout_s`` is a
:class:`~omnibench.errors.CalibrationFailed` carrying the last lines of its
stderr. The command runs in its own process group, killed at the timeout,
and is sent SIGKILL if the process that started it dies (Linux), so a runner
that kills a task kills its command too.

Training poses come from the file when it has them (OpenCV YAML
``extrinsic_parameters`` with ``omnibench_views``); otherwise omnibench poses
every training view with the intrinsics fixed (``info["poses"]`` says which).

A suite names one with a table (the field names are :data:`TABLE_FIELDS`)::

    [[methods]]
    name = "my-calib"            # the method name in the results
    kind = "external"
    command = "my_tool --corners {input}/corners.csv --out {output}/calibration.yaml"
    model = "mei"                # optional: the model it estimates (checked)
    timeout_s = 60

Without arguments it runs :mod:`omnibench.interop.example_calibrator`
(cv2.omnidir in a separate process), which makes it a smoke-testable method.
"""

from __future__ import annotations

import ctypes
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method

DEFAULT_COMMAND = "{python} -m omnibench.interop.example_calibrator {input} {output}"
TABLE_FIELDS = ("name", "kind", "command", "model", "timeout_s", "output", "keep_dir")
CALIBRATION_FILES = ("calibration.yaml", "camchain.yaml", "calibration.yml", "camchain.yml", "calib_results.txt")
_STDERR_LINES = 6
_PR_SET_PDEATHSIG = 1


def _child_setup():  # runs in the child between fork and exec
    os.setsid()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:  # not Linux: the process group kill at the timeout still applies
        pass


@METHODS.register("external")
class ExternalMethod(Method):
    """A command line calibrator (see the module docstring)."""

    name = "external"
    model = "mei"  # the default command's; an instance reports what it was told or what it read
    description = "any command: reads an exported corners folder, writes an OpenCV YAML or Kalibr camchain"
    solver = "an external command"
    needs: tuple[str, ...] = ()  # it gets the corners of any target; the command judges them

    def __init__(self, command: str | list[str] = DEFAULT_COMMAND, name: str = "external",
                 model: str | None = None, timeout_s: float = 60.0, output: str | None = None,
                 keep_dir: str | None = None):
        if isinstance(command, str):
            if not command.strip():
                raise ConfigError("external: command is empty", "command")
        elif not (isinstance(command, (list, tuple)) and command and all(isinstance(c, str) for c in command)):
            raise ConfigError("external: command must be a string or a list of strings", "command")
        self.command = command if isinstance(command, str) else list(command)
        self.name = str(name)
        self.declared_model = model
        if model is not None:
            from .models import MODELS

            MODELS.get(model, where=f"method {self.name}")
        # what the results rows can say before the command has run
        self.model = model or (type(self).model if self.command == DEFAULT_COMMAND else "unknown")
        self.timeout_s = float(timeout_s)
        if not self.timeout_s > 0:
            raise ConfigError("external: timeout_s must be positive", "timeout_s")
        self.output = output
        self.keep_dir = keep_dir

    @classmethod
    def from_table(cls, table: dict) -> "ExternalMethod":
        """The method a suite's ``[[methods]]`` table describes; ConfigError naming a bad field."""
        bad = sorted(set(table) - set(TABLE_FIELDS))
        if bad:
            raise ConfigError(f"unknown field methods.{bad[0]}; valid: {', '.join(TABLE_FIELDS)}", bad[0])
        if "command" not in table:
            raise ConfigError(f"method {table.get('name', 'external')!r}: an external method needs a command",
                              "command")
        if table.get("kind", "external") != "external":
            raise ConfigError(f"methods.kind {table['kind']!r} is not 'external'", "kind")
        kwargs = {k: v for k, v in table.items() if k != "kind"}
        return cls(**kwargs)

    def _argv(self, folder_in: Path, folder_out: Path, size) -> tuple[list[str] | str, bool]:
        values = {"input": str(folder_in), "output": str(folder_out), "python": sys.executable,
                  "image_width": str(int(size[0])), "image_height": str(int(size[1]))}
        try:
            if isinstance(self.command, str):
                return self.command.format(**{k: shlex.quote(v) for k, v in values.items()}), True
            return [c.format(**values) for c in self.command], False
        except (KeyError, IndexError, ValueError) as e:
            raise CalibrationFailed(f"{self.name}: bad placeholder in command ({e}); valid: "
                                    f"{', '.join('{' + k + '}' for k in values)}") from None

    def code_identity(self) -> str:
        """What the command runs, for the cache key: the digest of every file it names.

        A token of the command that is an existing file (a script, a binary,
        a configuration) counts by its content (Python by its normalised
        source), a module after ``-m`` by its source (omnibench's modules with
        their import closure); the command string is in the key already. A
        fixed script is therefore a cache miss, not its cached failure.
        """
        import importlib.util

        from omnibench.fingerprint import PACKAGE, fingerprint, source_digest

        tokens = shlex.split(self.command) if isinstance(self.command, str) else list(self.command)
        parts = []
        for prev, tok in zip([""] + tokens, tokens):
            if prev == "-m":
                if tok == PACKAGE or tok.startswith(PACKAGE + "."):
                    parts.append(f"-m {tok}:{fingerprint(tok)}")
                    continue
                try:
                    spec = importlib.util.find_spec(tok)
                except (ImportError, ValueError):
                    spec = None
                if spec is not None and spec.origin and os.path.isfile(spec.origin):
                    parts.append(f"-m {tok}:{source_digest(spec.origin)}")
            elif "{" not in tok and os.path.isfile(tok):
                parts.append(f"{tok}:{source_digest(tok)}")
        return "; ".join(parts)

    def _run(self, argv, shell: bool, cwd: Path) -> tuple[int, str, float]:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, shell=shell, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, preexec_fn=_child_setup)
        try:
            out, err = proc.communicate(timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.communicate()
            raise CalibrationFailed(f"{self.name}: the command ran past its {self.timeout_s:g} s limit",
                                    stage="timeout") from None
        return proc.returncode, (err or "") + ("" if err else out or ""), time.perf_counter() - t0

    def _calibration_file(self, folder_out: Path) -> Path:
        if self.output:
            path = folder_out / self.output
            if not path.is_file():
                raise CalibrationFailed(f"{self.name}: the command wrote no {self.output}")
            return path
        for name in CALIBRATION_FILES:
            if (folder_out / name).is_file():
                return folder_out / name
        found = sorted(p.name for p in folder_out.iterdir() if p.suffix in (".yaml", ".yml", ".xml", ".txt"))
        if len(found) == 1:
            return folder_out / found[0]
        raise CalibrationFailed(f"{self.name}: the command wrote no calibration file (expected one of "
                                f"{', '.join(CALIBRATION_FILES)}; found {', '.join(found) or 'nothing'})")

    def calibrate(self, observations: Observations) -> Calibration:
        from omnibench.interop.calibio import read_calibration
        from omnibench.interop.export import write_observations_folder

        if len(observations.views) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(observations.views)} views, need {self.min_views}",
                                    stage="data")
        if self.keep_dir:
            work = Path(self.keep_dir)
            work.mkdir(parents=True, exist_ok=True)
            tmp = None
        else:
            tmp = tempfile.TemporaryDirectory(prefix="omnibench-external-")
            work = Path(tmp.name)
        try:
            folder_in, folder_out = work / "input", work / "output"
            folder_out.mkdir(parents=True, exist_ok=True)
            try:
                write_observations_folder(observations, folder_in)
            except ConfigError as e:
                raise CalibrationFailed(f"{self.name}: cannot export the observations: {e}", stage="data") from None
            argv, shell = self._argv(folder_in, folder_out, observations.image_size)
            try:
                code, err, seconds = self._run(argv, shell, folder_out)
            except OSError as e:
                raise CalibrationFailed(f"{self.name}: cannot start the command: {e}", stage="error") from None
            tail = " | ".join(line.strip() for line in err.strip().splitlines()[-_STDERR_LINES:] if line.strip())
            if code != 0:
                raise CalibrationFailed(f"{self.name}: the command exited with status {code}" +
                                        (f": {tail}" if tail else ""))
            path = self._calibration_file(folder_out)
            try:
                cal = read_calibration(path, method=self.name)
            except ConfigError as e:
                raise CalibrationFailed(f"{self.name}: unreadable calibration file: {e}") from None
        finally:
            if tmp is not None:
                tmp.cleanup()
        if self.declared_model is not None and cal.model != self.declared_model:
            raise CalibrationFailed(f"{self.name}: declared model {self.declared_model}, the command wrote "
                                    f"{cal.model}")
        train_ids = {v.view for v in observations.views}
        poses = {i: T for i, T in cal.T_cam_target.items() if i in train_ids}
        how = "from the calibration file"
        if not poses:
            how = "estimated by omnibench with the intrinsics fixed"
            for v in observations.views:
                try:
                    poses[v.view] = cal.solve_pose(v)
                except CalibrationFailed:
                    pass
        if len(poses) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(poses)} training views could be posed, need {self.min_views}")
        info = {**cal.info, "command": self.command, "seconds": seconds, "poses": how, "stderr_tail": tail}
        out = self.result(observations, cal.params, poses, info, views_used=sorted(poses), model=cal.model)
        if not np.isfinite(out.info["rmse_train_px"]):
            raise CalibrationFailed(f"{self.name}: no training corner can be projected with the result")
        return out


__all__ = ["DEFAULT_COMMAND", "ExternalMethod", "TABLE_FIELDS"]
