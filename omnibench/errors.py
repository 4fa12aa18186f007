"""The exception types of omnibench (one per kind of failure)."""

#: where a run failed (the results column ``failure_stage``; "" for a run that succeeded):
#: "data" too few usable views or corners, or the data lacks what the method needs; "initialisation" the
#: start (a linear or closed-form estimate, a focal scan, a start pose) failed; "optimisation" the refinement
#: failed or left the model's domain; "sanity" the result did not pass the runner's sanity gate;
#: "timeout" the task ran past its time limit; "error" a bug or a broken environment (an exception that is
#: not CalibrationFailed, a peer that cannot be run); "skipped" the task was not run (a missing prior, a
#: peer not installed).
FAILURE_STAGES = ("data", "initialisation", "optimisation", "sanity", "timeout", "error", "skipped")


class OmnibenchError(Exception):
    """Base class of every error omnibench raises on purpose."""


class ConfigError(OmnibenchError, ValueError):
    """A suite, rig or dataset file is malformed or names something unknown.

    The message names the file, the line where known, the field and the valid
    choices. ``field`` is the dotted name of the offending field, when there is
    one, so that a caller that has the file's text can add the line number.
    """

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


class CalibrationFailed(OmnibenchError):
    """A method could not produce a calibration; ``reason`` says why, ``stage`` where.

    ``stage`` is one of :data:`FAILURE_STAGES`. The default, "optimisation",
    is right for most raise sites (a solver that failed, a non-finite or
    out-of-domain solution, a peer's refinement that gave up); a site that
    fails on its input says "data", a site of a method's start (linear
    estimate, focal scan, start pose) says "initialisation". A site that
    re-raises another CalibrationFailed passes its ``stage`` on.

    The runner records the reason in the results row (``status = "failed"``,
    ``failure_stage = stage``) and goes on: a method that does not converge on
    a rig is a result.
    """

    def __init__(self, reason: str, stage: str = "optimisation"):
        if stage not in FAILURE_STAGES:
            raise ValueError(f"unknown failure stage {stage!r}; valid: {', '.join(FAILURE_STAGES)}")
        super().__init__(reason)
        self.reason = reason
        self.stage = stage

    def __reduce__(self):  # picklable with its stage (forked tasks, the cache)
        return (type(self), (self.reason, self.stage))
