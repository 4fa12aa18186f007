"""Suite files: what to run, validated completely before anything runs.

A suite is TOML::

    [suite]
    name = "quick"
    seed = 7                  # every dataset, split and noise draw derives from it
    views = 12                # views rendered per dataset
    heldout_fraction = 0.25   # views kept out of calibration, for rmse_heldout_px
    repetitions = 1           # datasets per rig (new poses, new noise)
    spp = 16                  # samples per pixel of the renders
    sampler = "independent"   # or "stratified" (a jittered grid; spp a square): less noise at edges
    timeout_s = 120           # CPU-time limit of one calibration (a hung method becomes a "timeout" row)
    wall_timeout_s = 0        # its wall-clock cap (0: 4 * timeout_s + 60 s; for a method that waits)
    methods = ["opencv-omnidir", "opencv-omnidir-ucm", "opencv-fisheye"]

    [[suite.observations]]    # one or more observation modes
    mode = "points"           # "points" (q_true + noise) or "images" (detector)
    sigma_px = 0.5            # per-axis noise in points mode

    [[sweeps]]                # optional: one rig per value of one field of a base rig
    name = "misalignment"
    file = "../rigs/hyper-central.toml"
    field = "misalignment.translation"
    values = [[0, 0, 0], [0.001, 0, 0], [0.003, 0, 0]]
                              # (field = "sigma_px": the points-mode noise; field = "render.<name>",
                              # e.g. "render.full_well_e": one [suite.render] field, the base rig
                              # rendered with each value over the suite's [suite.render])

    [suite.render]            # optional image realism (renderers/realism.py): noise, blur,
    background = "room"       # vignetting, gamma, bit depth, a textured room
    read_noise_e = 8.0

    [suite.crossval]          # optional: calibrate on N, N-1, ... views, 10 random subsets each,
    enabled = true            # validate on the rest (Gasparini et al. 2009, section 6)
    rigs = ["hyper"]          # optional: only these rigs / methods (empty: all)

    [suite.montecarlo]        # optional: the uncertainty's truth check (issue 15): each rig's rep-0
    enabled = true            # dataset, main split, calibrated `seeds` times on points-mode noise of
    seeds = 100               # sigma_px (cv_subset k = noise seed k), plus once on exact points
    sigma_px = 0.5            # (cv_subset -1, sigma 0): rows with split = "montecarlo"
    rigs = ["hyper-central"]  # optional: only these rigs / methods (empty: all)
    methods = ["ba-ucm"]
    grid_step_px = 32         # the grid of the predicted uncertainty map of these rows

    [suite.seeds]             # optional: success rates over `seeds` new random view sets per rig
    enabled = true            # (points only, no image render; OUT/datasets/<rig>-seed<k>), points-mode
    seeds = 50                # noise of sigma_px, the main split's rule: rows with split = "seeds",
    sigma_px = 0.5            # cv_subset k, dataset_seed; failure_stage says where a run failed
    rigs = []                 # optional: only these rigs / methods (empty: all)
    methods = []

    [suite.detectors]         # optional: the detector benchmark (bench/detectors_step.py; issue 16):
    enabled = true            # every corner detector variant on the same renders of these rigs and
    rigs = ["fisheye-195"]    # targets, against q_true, by ray angle, at a blur and a noise sweep
    targets = [{ kind = "aprilgrid", tags = [4, 3], tag_size_m = 0.05 }]   # (OUT/detectors.csv);
    blur_px = [0.0, 1.2]      # `omnibench detectors SUITE --out DIR` runs only this stage

    [suite.unwarp]            # optional: Jeng and Tsai's Figs. 12-13 (bench/unwarp_step.py): the
    rig = "hyper-jeng-tsai-2008"   # pseudo scene through this rig, unwarped by each calibration
    noncentral = "jeng-tsai-2008"
    central = ["gasparini-2009", "opencv-omnidir"]

    [[methods]]               # optional: a configured method (e.g. any command line calibrator)
    name = "my-calibrator"
    kind = "external"
    command = "my_calib --in {input} --out {output}"

    [check.images]            # optional: tolerances of `omnibench check` (bench/baseline.py),
    rmse_heldout_px = { rel = 0.05, floor = 0.002 }   # per observation mode or for all ([check])

    [target]                  # optional, defaults: 9 x 6 inner corners, 40 mm
    inner_corners = [9, 6]

    [[rigs]]                  # a rig by path (relative to the suite file) ...
    name = "hyper-central"
    file = "../rigs/hyper-central.toml"

    [[rigs]]                  # ... or inline
    name = "fisheye-180"
    [rigs.rig]
    kind = "fisheye"
    [rigs.target]             # optional: this rig's own target instead of [target]
    kind = "corner-cube"      # (three chessboards: for methods that need a 3d_target)
    [rigs.pose]               # optional: this rig's own pose fields, merged over the suite's [pose]
    partial_share = 0.5       # (renderers/poses.py POSE_FIELDS; e.g. partial views for this rig only;
                              # the rig's datasets and their cache keys use the merged table)
    [rigs.render]             # optional: this rig's own realism, merged over the suite's [suite.render]
    defocus_sigma_px = 1.0    # (renderers/realism.py REALISM_FIELDS; likewise the merged table)

    [[rigs]]                  # ... or an existing dataset folder (real images:
    name = "mei-para"         # observations "corners" or "images"), used as it is
    dataset = "../../datasets/mei-paracatadioptric"

Errors (unknown rig kind, method, field, mode) name the file, the line and
the valid choices.
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from omnibench.errors import ConfigError
from omnibench.observe import MODES
from omnibench.renderers.poses import POSE_FIELDS, check_pose
from omnibench.renderers.rigs import load_rig
from omnibench.renderers.realism import REALISM_FIELDS, realism_spec
from omnibench.renderers.scene import SAMPLERS
from omnibench.renderers.targets import load_target
from omnibench.spec import Field, fill_spec

SUITE_FIELDS = {
    "name": Field("suite", "suite name (used in reports)"),
    "seed": Field(0, "base seed of every dataset, split and noise draw"),
    "views": Field(12, "views rendered per dataset", minimum=1),
    "heldout_fraction": Field(0.25, "fraction of views held out of calibration"),
    "repetitions": Field(1, "datasets per rig", minimum=1),
    "spp": Field(16, "samples per pixel of the renders", minimum=1),
    "sampler": Field("independent", "Mitsuba's pixel sampler: 'independent' (random positions: edge pixels carry "
                     "Monte-Carlo noise of up to 0.1 of the contrast at 16 spp) or 'stratified' (a jittered "
                     "sqrt(spp) x sqrt(spp) grid: far less, for image-based methods such as photometric-*; spp "
                     "must be a square)", choices=SAMPLERS),
    "timeout_s": Field(120.0, "CPU-time limit of one calibration task (user + system time of its process, so "
                       "machine load does not turn a result into a timeout)", "s", minimum=0.0, exclusive=True),
    "wall_timeout_s": Field(0.0, "wall-clock cap of one calibration task, for a method that waits without "
                            "computing (0: 4 * timeout_s + 60 s)", "s", minimum=0.0),
    "render": REALISM_FIELDS,
    "projection_diff": Field(False, "also calibrate on two disjoint halves of the training views and "
                             "report their projection difference (mrcal-style)"),
    "projection_diff_rigs": Field([], "rig names for projection_diff (empty: every rig)"),
    "methods": Field([], "method names (see `omnibench methods`)"),
    "crossval": {
        "enabled": Field(False, "also run cross-validation stages (Gasparini et al. 2009, section 6)"),
        "subsets": Field(10, "random training subsets per stage"),
        "min_views": Field(0, "smallest training set (0: each method's own minimum)"),
        "rigs": Field([], "rig names to cross-validate (empty: every rig)"),
        "methods": Field([], "method names to cross-validate (empty: every method)"),
    },
    "observations": Field([], "observation modes: tables with mode and sigma_px"),
}
#: ``[suite.montecarlo]``: N noise draws on the same views (rows ``split = "montecarlo"``, bench/runner.py)
MONTECARLO_FIELDS = {
    "enabled": Field(False, "also run the Monte-Carlo stage: the main split of each rig's rep-0 dataset, "
                     "calibrated on `seeds` points-mode noise draws and once on exact points"),
    "seeds": Field(100, "noise draws (rows cv_subset 0..seeds-1; the exact reference is cv_subset -1)", minimum=1),
    "sigma_px": Field(0.5, "per-axis Gaussian noise of the draws", "px", minimum=0.0, exclusive=True),
    "rigs": Field([], "rig names of the stage (empty: every rig with a rig model)"),
    "methods": Field([], "method names of the stage (empty: every method)"),
    "grid_step_px": Field(32, "pixel grid step of the predicted uncertainty map of these rows", "px", minimum=1),
}
SUITE_FIELDS["montecarlo"] = MONTECARLO_FIELDS
#: ``[suite.seeds]``: success rates over new random view sets (rows ``split = "seeds"``, bench/runner.py)
SEEDS_FIELDS = {
    "enabled": Field(False, "also run the seeds stage: per rig `seeds` new datasets (new random poses, points "
                     "only), each calibrated by every selected method on the main split's rule"),
    "seeds": Field(50, "datasets per rig (rows cv_subset 0..seeds-1)", minimum=1),
    "sigma_px": Field(0.5, "per-axis Gaussian noise of the points-mode observations", "px", minimum=0.0),
    "rigs": Field([], "rig names of the stage (empty: every rig with a rig model)"),
    "methods": Field([], "method names of the stage (empty: every method)"),
}
SUITE_FIELDS["seeds"] = SEEDS_FIELDS
#: ``[suite.unwarp]``: Jeng and Tsai's Figs. 12-13 after the calibrations (``bench/unwarp_step.py``)
UNWARP_FIELDS = {
    "rig": Field("", "a [[rigs]] name: its rig sees Jeng and Tsai's pseudo scene, unwarped into the top "
                 "view and four side views (empty: no unwarping step)"),
    "noncentral": Field("jeng-tsai-2008", "the non-central calibration: a suite method name (empty: none)"),
    "central": Field([], "single-viewpoint calibrations: suite method names, e.g. gasparini-2009, opencv-omnidir"),
    "nominal_svp": Field(True, "also unwarp under the paper's single-viewpoint assumption (eq. 1): the "
                         "nominal mirror and intrinsics, the camera assumed aligned"),
    "obs_mode": Field("points", "the observation mode whose main-split calibrations are used (its first "
                      "suite.observations entry)", choices=MODES),
    "spp": Field(16, "samples per pixel of the omni-image render"),
    "view_width": Field(320, "unwarped view width", "px"),
    "view_height": Field(240, "unwarped view height", "px"),
    "ground_depth_m": Field(2.0, "the ground and the top view, this far below the mirror", "m"),
    "top_size_m": Field(4.0, "top view height (its width follows the view's aspect)", "m"),
    "side_distance_m": Field(1.4142135623730951, "side-view planes' distance from the mirror axis", "m"),
    "side_width_m": Field(2.8284271247461903, "side-view width", "m"),
    "side_height_m": Field(2.0, "side-view height", "m"),
    "side_centre_depth_m": Field(1.0, "side-view centre, this far below the mirror", "m"),
}
SUITE_FIELDS["unwarp"] = UNWARP_FIELDS
#: ``[suite.detectors]``: the detector benchmark (``bench/detectors_step.py``, ``omnibench detectors``)
DETECTORS_FIELDS = {
    "enabled": Field(False, "also run the detector benchmark after the calibrations: every corner detector "
                     "variant on the same renders, against q_true, by ray angle, blur and noise"),
    "rigs": Field([], "rig names of the stage (empty: every rig with a rig model)"),
    "targets": Field([], "target kinds or target tables (empty: chessboard, charuco, aprilgrid, where registered)"),
    "views": Field(6, "views rendered per rig and target", minimum=1),
    "spp": Field(16, "samples per pixel of the stage's renders", minimum=1),
    "blur_px": Field([], "the blur sweep: defocus_sigma_px values (empty: 0, 0.7, 1.5)"),
    "noise": Field([], "the noise sweep: scales of the base noise (0: none; empty: 0, 1, 2)"),
    "base_blur_px": Field(0.7, "the blur of the noise sweep and of the report's table", "px", minimum=0.0),
    "base_noise": Field(1.0, "the noise scale of the blur sweep and of the report's table", minimum=0.0),
    "render": Field({}, "the base realism (a [render] table; empty: the suite's [suite.render], else shot "
                    "noise of a 20 ke- well, read noise 5 e-, gamma 2.2, vignetting 0.7, the room)"),
    "real": Field(True, "also run the chessboard detectors on the suite's real dataset entries"),
    "real_datasets": Field([], "more real dataset folders (relative to the suite file) for the real part"),
}
SUITE_FIELDS["detectors"] = DETECTORS_FIELDS
OBS_FIELDS = {
    "mode": Field("points", "observation mode", choices=MODES),
    "sigma_px": Field(0.0, "per-axis Gaussian noise on q_true (points mode)", "px", minimum=0.0),
}
RIG_ENTRY_KEYS = ("name", "file", "rig", "dataset", "target", "pose", "render")


@dataclass
class RigEntry:
    name: str
    table: dict  # the [rig] table as given (kind + fields); for a dataset entry its rig block
    rig: object  # the built Rig (validated); None for an existing dataset folder
    dataset: Path | None = None  # an existing dataset folder (e.g. real images), used as it is
    sweep: dict | None = None  # {"name", "field", "value"} for rigs generated by a [[sweeps]] entry
    target: dict | None = None  # this rig's own [rigs.target] (replaces the suite's [target]), filled spec
    observations: list | None = None  # this rig's own observation modes (a noise sweep), else the suite's
    #: this rig's pose table: its own ``[rigs.pose]`` merged over the suite's ``[pose]``, filled; None without one
    pose: dict | None = None
    #: this rig's realism: its own ``[rigs.render]`` (or a ``render.<name>`` sweep's value) merged over the
    #: suite's ``[suite.render]``, filled (:func:`~omnibench.renderers.realism.realism_spec`); None without one
    render: dict | None = None

    @property
    def kind(self) -> str:
        return self.rig.kind if self.rig is not None else self.table.get("kind", "real")

    @property
    def central(self):
        return self.rig.central if self.rig is not None else self.table.get("central")


@dataclass
class Suite:
    path: Path | None
    text: str
    spec: dict
    target: dict
    pose: dict
    rigs: list[RigEntry]
    observations: list[dict]
    methods: list[str]
    sha256: str = field(default="")
    check: dict = field(default_factory=dict)  # regression tolerances: mode or '*' -> metric -> {rel, floor}
    #: display name -> {"kind": registry name, "kwargs": constructor arguments} (``[[methods]]`` tables)
    method_specs: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec["name"]


def line_of(text: str, needle: str) -> int | None:
    """1-based number of the first line of ``text`` containing ``needle``."""
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line.split("#", 1)[0]:
            return i
    return None


def line_of_key(text: str, key: str) -> int | None:
    """1-based number of the first line of ``text`` that assigns ``key`` (``key = ...``, also inline)."""
    pattern = re.compile(r"(^|[\s{,.])" + re.escape(key) + r"\s*=")
    for i, line in enumerate(text.splitlines(), 1):
        if pattern.search(line.split("#", 1)[0]):
            return i
    return None


def _located(e: ConfigError, path, text: str, hint: str | None = None) -> ConfigError:
    """The same error, prefixed ``file:line:`` from the offending field (the line that sets it)."""
    line = line_of(text, hint) if hint else None
    if line is None and e.field:
        line = line_of_key(text, e.field.split(".")[-1])
    where = f"{path}:{line}" if line else f"{path}"
    return ConfigError(f"{where}: {e}", e.field)


def _load_toml(path: Path) -> tuple[dict, str]:
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML: {e}") from None


def load_rig_file(path) -> tuple[dict, object]:
    """A rig file: a ``[rig]`` table. Returns the table and the built rig."""
    path = Path(path)
    doc, text = _load_toml(path)
    if set(doc) - {"rig"} or "rig" not in doc:
        raise ConfigError(f"{path}: a rig file holds one [rig] table, found: {', '.join(doc) or 'nothing'}")
    try:
        return doc["rig"], load_rig(doc["rig"])
    except ConfigError as e:
        raise _located(e, path, text, hint=_kind_hint(e, doc["rig"])) from None


def _kind_hint(e: ConfigError, table: dict) -> str | None:
    kind = table.get("kind") if isinstance(table, dict) else None
    return f'"{kind}"' if kind and "rig kind" in str(e) else None


SWEEP_KEYS = ("name", "file", "rig", "field", "values")


def _set_dotted(table: dict, dotted: str, value) -> dict:
    import copy

    out = copy.deepcopy(table)
    node = out
    *parents, last = dotted.split(".")
    for k in parents:
        node = node.setdefault(k, {})
    node[last] = value
    return out


def _sweep_entries(sweeps: list, path, text: str) -> list[RigEntry]:
    """``[[sweeps]]``: one rig per value of one field of a base rig.

    ``name``, a base rig (``file`` or a ``[sweeps.rig]`` table), ``field``
    (dotted, e.g. ``misalignment.translation``) and ``values``. The rigs are
    named ``NAME:FIELD=VALUE`` and their rows carry ``sweep``,
    ``sweep_field`` and ``sweep_value``. ``field = "sigma_px"`` sweeps the
    observation noise instead: the base rig with one points-mode observation
    of each ``sigma_px`` (in place of the suite's observation modes).
    ``field = "render.<name>"`` (a key of ``REALISM_FIELDS``, e.g.
    ``render.full_well_e``) sweeps the image realism instead: the base rig
    rendered with ``{name: value}`` over the suite's ``[suite.render]``
    (the entry's ``render``, merged by :func:`_merge_rig_renders`).
    """
    out = []
    base = Path(path).parent if path else Path.cwd()
    for i, sweep in enumerate(sweeps):
        _check_sweep_keys(i, sweep, path, text)
        base_table = load_rig_file(base / sweep["file"])[0] if "file" in sweep else sweep["rig"]
        noise = sweep["field"] == "sigma_px"
        realism = _realism_field(i, sweep, path, text)
        for value in sweep["values"]:
            if noise and not (isinstance(value, (int, float)) and value >= 0):
                raise _located(ConfigError(f"sweeps[{i}] ({sweep['name']}): sigma_px values are numbers >= 0, "
                                           f"got {value!r}", "values"), path, text, hint="values")
            if realism is not None:
                try:
                    realism_spec({realism: value}, f"sweeps[{i}] ({sweep['name']})")
                except ConfigError as e:
                    raise _located(e, path, text, hint="values") from None
            rig_table = base_table if noise or realism else _set_dotted(base_table, sweep["field"], value)
            try:
                rig = load_rig(rig_table)
            except ConfigError as e:
                raise _located(e, path, text, hint=sweep["field"].split(".")[-1]) from None
            name = f"{sweep['name']}:{sweep['field'].split('.')[-1]}={_value_label(value)}"
            out.append(RigEntry(name, rig_table, rig,
                                sweep={"name": sweep["name"], "field": sweep["field"], "value": value},
                                observations=[{"mode": "points", "sigma_px": float(value)}] if noise else None,
                                render={realism: value} if realism else None))
    return out


def _realism_field(i: int, sweep: dict, path, text: str) -> str | None:
    """The ``REALISM_FIELDS`` key of a ``field = "render.<name>"`` sweep; None for any other field."""
    dotted = sweep["field"]
    if dotted != "render" and not dotted.startswith("render."):
        return None
    name = dotted.partition(".")[2]
    if name not in REALISM_FIELDS:
        e = ConfigError(f"sweeps[{i}] ({sweep['name']}): unknown render field {dotted!r}; valid: "
                        f"{', '.join('render.' + k for k in sorted(REALISM_FIELDS))}", "field")
        raise _located(e, path, text, hint=f'"{dotted}"')
    return name


def _check_sweep_keys(i: int, sweep: dict, path, text: str) -> None:
    """``[[sweeps]]`` entry ``i`` has only known keys, the required ones, and exactly one base rig."""
    bad = sorted(set(sweep) - set(SWEEP_KEYS))
    if bad:
        raise _located(ConfigError(f"unknown field sweeps[{i}].{bad[0]}; valid: {', '.join(SWEEP_KEYS)}", bad[0]),
                       path, text)
    for k in ("name", "field", "values"):
        if k not in sweep:
            raise _located(ConfigError(f"sweeps[{i}] needs '{k}'", "sweeps"), path, text, hint="[[sweeps]]")
    if ("file" in sweep) == ("rig" in sweep):
        raise _located(ConfigError(f"sweeps[{i}] needs exactly one of 'file' or a [sweeps.rig] table", "name"),
                       path, text, hint=f'"{sweep["name"]}"')


def _value_label(value) -> str:
    """A swept value as it appears in the rig's name: ``0.003,0,0`` for a list, ``0.5`` for a number."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return ",".join(f"{x:g}" for x in value)
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def _parse_check(table: dict, path, text: str) -> dict:
    """``[check]``: tolerances of ``omnibench check``, ``{mode or "*": {metric: {rel, floor}}}``.

    ``[check] metric = {rel = .., floor = ..}`` applies to every observation
    mode, ``[check.images] metric = {..}`` to one (see bench/baseline.py).
    """
    from .baseline import CHECKED

    fields = {"rel": Field(0.0, "relative tolerance (of |base|)"),
              "floor": Field(0.0, "smallest allowed change, in the metric's unit")}
    out: dict[str, dict] = {}

    def one(mode: str, metric: str, tol) -> None:
        if metric not in CHECKED:
            e = ConfigError(f"unknown checked metric check.{metric}; valid: {', '.join(sorted(CHECKED))} "
                            f"(or an observation mode: {', '.join(MODES)})", metric)
            raise _located(e, path, text)
        try:
            out.setdefault(mode, {})[metric] = fill_spec(fields, tol if isinstance(tol, dict) else {"floor": tol},
                                                         prefix=f"check.{metric}.")
        except ConfigError as e:
            raise _located(e, path, text, hint=metric) from None

    for name, value in table.items():
        if name in MODES and isinstance(value, dict) and all(isinstance(v, dict) for v in value.values()):
            for metric, tol in value.items():
                one(name, metric, tol)
        else:
            one("*", name, value)
    return out


def restrict(suite: Suite, rigs=None, methods=None) -> Suite:
    """The suite with only these rigs and methods (None or empty: all); unknown names are a ConfigError."""
    import dataclasses

    for what, names, valid in (("rig", rigs, [r.name for r in suite.rigs]), ("method", methods, suite.methods)):
        for n in names or ():
            if n not in valid:
                raise ConfigError(f"the suite {suite.name!r} has no {what} {n!r}; valid: {', '.join(valid)}")
    kept_rigs = [r for r in suite.rigs if not rigs or r.name in rigs]
    kept_methods = [m for m in suite.methods if not methods or m in methods]
    spec = suite.spec
    if "unwarp" in spec:
        spec = {**spec, "unwarp": _restricted_unwarp(spec["unwarp"], kept_rigs, kept_methods)}
    for stage in ("crossval", "montecarlo", "seeds", "detectors"):
        if stage in spec:
            spec = {**spec, stage: _restricted_stage(spec[stage], kept_rigs, kept_methods)}
    return dataclasses.replace(suite, rigs=kept_rigs, methods=kept_methods, spec=spec)


def _restricted_stage(stage: dict, rigs: list, methods: list[str]) -> dict:
    """``[suite.crossval]``, ``[suite.montecarlo]``, ``[suite.seeds]`` or ``[suite.detectors]`` of a restricted suite: its rig and
    method filters keep only the kept names; a filter left empty by the restriction turns the stage off
    (an empty filter means "all", which the restriction did not ask for)."""
    out = dict(stage)
    kept_rigs = {r.name for r in rigs}
    for what, kept in (("rigs", kept_rigs), ("methods", set(methods))):
        if out.get(what):
            out[what] = [n for n in out[what] if n in kept]
            if not out[what]:
                out["enabled"] = False
    return out


def _restricted_unwarp(unwarp: dict, rigs: list, methods: list[str]) -> dict:
    """``[suite.unwarp]`` of a restricted suite: off without its rig or its non-central method, else
    with only the kept central methods."""
    if not unwarp.get("rig"):
        return unwarp
    if unwarp["rig"] not in {r.name for r in rigs} or (unwarp["noncentral"] and unwarp["noncentral"] not in methods):
        return {**unwarp, "rig": ""}
    return {**unwarp, "central": [m for m in unwarp["central"] if m in methods]}


def load_suite(path) -> Suite:
    path = Path(path)
    doc, text = _load_toml(path)
    return parse_suite(doc, text, path)


def parse_suite(doc: dict, text: str, path) -> Suite:
    """The suite of a parsed TOML ``doc``, validated completely; ``text`` (the file) locates errors."""
    _check_tables(doc, path, text)
    spec, target, pose = _suite_tables(doc, path, text)
    methods, method_specs = _suite_methods(doc, spec, path, text)
    observations = _observation_modes(spec, path, text)
    rigs = _rig_entries(doc, path, text)
    _merge_rig_poses(rigs, doc.get("pose", {}), path, text)
    _merge_rig_renders(rigs, spec["render"], path, text)
    _check_rig_and_method_filters(spec, rigs, methods, path, text)
    _check_unwarp(spec, rigs, methods, observations, path, text)
    check = _parse_check(doc.get("check", {}), path, text)
    return Suite(
        method_specs=method_specs,
        check=check,
        path=Path(path) if path else None,
        text=text,
        spec=spec,
        target=target,
        pose=pose,
        rigs=rigs,
        observations=observations,
        methods=methods,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
    )


SUITE_TABLES = ("check", "methods", "pose", "rigs", "suite", "sweeps", "target")


def _check_tables(doc: dict, path, text: str) -> None:
    unknown = sorted(set(doc) - set(SUITE_TABLES))
    if unknown:
        e = ConfigError(f"unknown table [{unknown[0]}]; valid: {', '.join(SUITE_TABLES)}", unknown[0])
        raise _located(e, path, text, hint=f"[{unknown[0]}")


def _suite_tables(doc: dict, path, text: str) -> tuple[dict, dict, dict]:
    """``[suite]``, ``[target]`` and ``[pose]`` with their defaults filled, and the suite's bounds checked."""
    try:
        spec = fill_spec(SUITE_FIELDS, doc.get("suite", {}), prefix="suite.")
        spec["render"] = realism_spec(spec["render"])
        target = load_target(doc.get("target", {})).spec
        pose = check_pose(fill_spec(POSE_FIELDS, doc.get("pose", {}), prefix="pose."))
    except ConfigError as e:
        raise _located(e, path, text) from None
    if spec["sampler"] == "stratified" and round(spec["spp"] ** 0.5) ** 2 != spec["spp"]:
        raise _located(ConfigError(f"suite.spp must be a square with sampler = 'stratified' (a sqrt(spp) x "
                                   f"sqrt(spp) grid), not {spec['spp']}", "spp"), path, text)
    for key, lo in (("views", 2), ("repetitions", 1), ("spp", 1)):
        if spec[key] < lo:
            raise _located(ConfigError(f"suite.{key} must be at least {lo}", key), path, text)
    if not 0 <= spec["heldout_fraction"] < 1:
        raise _located(ConfigError("suite.heldout_fraction must be in [0, 1)", "heldout_fraction"), path, text)
    return spec, target, pose


def _suite_methods(doc: dict, spec: dict, path, text: str) -> tuple[list[str], dict]:
    """The method names in run order, and ``{name: {"kind", "kwargs"}}`` for each.

    ``suite.methods`` names registered methods or ``[[methods]]`` tables; a
    table's name that ``suite.methods`` does not list runs after the listed ones.
    """
    methods = list(spec["methods"])
    configured = {t.get("name") for t in doc.get("methods", []) if isinstance(t, dict)}
    method_specs = _listed_methods(methods, configured, path, text)
    for i, table in enumerate(doc.get("methods", [])):
        name, kind = _configured_method(i, table, path, text)
        if name in method_specs:
            raise _located(ConfigError(f"two methods are named {name!r}", "name"), path, text, hint=f'"{name}"')
        if name not in methods:
            methods.append(name)
        method_specs[name] = {"kind": kind, "kwargs": {k: v for k, v in table.items() if k != "kind"}}
    if not methods:
        raise _located(ConfigError("suite.methods lists no method (and there is no [[methods]] table)", "methods"),
                       path, text)
    return methods, method_specs


def _listed_methods(methods: list[str], configured: set, path, text: str) -> dict:
    """``{name: {"kind": name, "kwargs": {}}}`` for each registered method of ``suite.methods``.

    A name of a ``[[methods]]`` table (in ``configured``) is left to that table.
    """
    from omnibench.methods import METHODS

    method_specs = {}
    for name in methods:
        if name in configured:
            continue
        try:
            METHODS.get(name)
        except ConfigError as e:
            if configured - {None}:
                e = ConfigError(f"{e}; or a [[methods]] table's name: {', '.join(sorted(configured - {None}))}",
                                e.field)
            raise _located(e, path, text, hint=f'"{name}"') from None
        method_specs[name] = {"kind": name, "kwargs": {}}
    return method_specs


def _configured_method(i: int, table, path, text: str) -> tuple[str, str]:
    """The name and kind of ``[[methods]]`` table ``i`` (``{name, kind, ...the kind's fields}``), validated."""
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method

    kind = table.get("kind") if isinstance(table, dict) else None
    if not kind or "name" not in table:
        raise _located(ConfigError(f"methods[{i}] needs 'name' and 'kind'", "methods"), path, text,
                       hint="[[methods]]")
    try:
        build_method(METHODS.get(kind), dict(table))  # validated now, built again in the task
    except ConfigError as e:
        raise _located(e, path, text, hint=f'"{table["name"]}"' if e.field in (None, "kind") else None) from None
    return table["name"], kind


def _observation_modes(spec: dict, path, text: str) -> list[dict]:
    """``suite.observations`` with each entry's defaults filled; at least one."""
    if not spec["observations"]:
        raise _located(ConfigError("suite.observations lists no observation mode", "observations"), path, text)
    observations = []
    for obs in spec["observations"]:
        try:
            observations.append(fill_spec(OBS_FIELDS, obs, prefix="suite.observations."))
        except ConfigError as e:
            hint = f'"{obs.get("mode")}"' if isinstance(obs, dict) and "mode" in str(e) else None
            raise _located(e, path, text, hint=hint) from None
    return observations


def _rig_entries(doc: dict, path, text: str) -> list[RigEntry]:
    """The ``[[rigs]]`` entries, then the rigs of the ``[[sweeps]]``; names are unique."""
    entries = doc.get("rigs", [])
    if not entries and not doc.get("sweeps"):
        raise _located(ConfigError("the suite lists no [[rigs]]", "rigs"), path, text, hint="[suite]")
    base = Path(path).parent if path else Path.cwd()
    rigs: list[RigEntry] = []
    for i, entry in enumerate(entries):
        rig = _rig_entry(i, entry, base, path, text)
        _append_unique(rigs, rig, path, text, hint=f'"{rig.name}"')
    for rig in _sweep_entries(doc.get("sweeps", []), path, text):
        # no hint: a generated name is not in the file, the error points at the first name
        _append_unique(rigs, rig, path, text, hint=None)
    return rigs


def _append_unique(rigs: list[RigEntry], rig: RigEntry, path, text: str, hint: str | None) -> None:
    if any(r.name == rig.name for r in rigs):
        raise _located(ConfigError(f"two rigs are named {rig.name!r}", "name"), path, text, hint=hint)
    rigs.append(rig)


def _rig_entry(i: int, entry: dict, base: Path, path, text: str) -> RigEntry:
    """``[[rigs]]`` entry ``i``: a rig file, an inline ``[rigs.rig]`` table or a dataset folder.

    Relative paths are relative to ``base``, the suite file's folder.
    """
    bad = sorted(set(entry) - set(RIG_ENTRY_KEYS))
    if bad:
        e = ConfigError(f"unknown field rigs[{i}].{bad[0]}; valid: {', '.join(RIG_ENTRY_KEYS)}", bad[0])
        raise _located(e, path, text)
    name = entry.get("name", f"rig{i}")
    if sum(k in entry for k in ("file", "rig", "dataset")) != 1:
        e = ConfigError(f"rigs[{i}] ({name}) needs exactly one of 'file', 'dataset' or a [rigs.rig] table", "name")
        raise _located(e, path, text, hint=f'"{name}"')
    own_pose = dict(entry["pose"]) if "pose" in entry else None  # checked merged (_merge_rig_poses)
    own_render = entry.get("render")  # checked merged (_merge_rig_renders)
    own_target = None
    if "target" in entry:
        try:
            own_target = load_target(entry["target"]).spec
        except ConfigError as e:
            raise _located(e, path, text, hint=f'"{name}"') from None
    if "dataset" in entry:
        if own_target is not None:
            e = ConfigError(f"rigs[{i}] ({name}): a dataset folder brings its own target; drop [rigs.target]",
                            "target")
            raise _located(e, path, text, hint=f'"{name}"')
        if own_pose is not None:
            e = ConfigError(f"rigs[{i}] ({name}): a dataset folder brings its own poses; drop [rigs.pose]", "pose")
            raise _located(e, path, text, hint=f'"{name}"')
        if own_render is not None:
            e = ConfigError(f"rigs[{i}] ({name}): a dataset folder brings its own images; drop [rigs.render]",
                            "render")
            raise _located(e, path, text, hint=f'"{name}"')
        return _dataset_entry(name, base / entry["dataset"], entry["dataset"], path, text)
    if "file" in entry:
        table, rig = load_rig_file(base / entry["file"])
    else:
        table = entry["rig"]
        try:
            rig = load_rig(table)
        except ConfigError as e:
            raise _located(e, path, text, hint=_kind_hint(e, table)) from None
    return RigEntry(name, table, rig, target=own_target, pose=own_pose, render=own_render)


def _merge_rig_poses(rigs: list[RigEntry], suite_pose: dict, path, text: str) -> None:
    """Each ``[rigs.pose]`` (as given) becomes that rig's whole pose table: merged over the suite's ``[pose]``
    (as given), defaults filled."""
    for r in rigs:
        if r.pose is not None:
            try:
                r.pose = check_pose(fill_spec(POSE_FIELDS, {**suite_pose, **r.pose}, prefix="rigs.pose."))
            except ConfigError as e:
                raise _located(e, path, text, hint=f'"{r.name}"') from None


def _merge_rig_renders(rigs: list[RigEntry], suite_render: dict, path, text: str) -> None:
    """Each rig's own render table (``[rigs.render]`` or a ``render.<name>`` sweep's value, as given) becomes
    its whole realism table: merged over the suite's ``[suite.render]`` (filled), checked by ``realism_spec``."""
    for r in rigs:
        if r.render is None:
            continue
        try:
            if not isinstance(r.render, dict):
                raise ConfigError(f"rig {r.name!r}: [rigs.render] must be a table, got {r.render!r}", "render")
            r.render = realism_spec({**suite_render, **r.render}, f"rig {r.name!r}")
        except ConfigError as e:
            # a generated (sweep) rig's name is not in the file: point at its sweep's name
            raise _located(e, path, text, hint=f'"{r.sweep["name"] if r.sweep else r.name}"') from None


def _dataset_entry(name: str, folder: Path, as_written: str, path, text: str) -> RigEntry:
    """A ``[[rigs]]`` entry of an existing dataset folder (``dataset = as_written``), used as it is."""
    from omnibench.dataset import load_dataset

    try:
        ds = load_dataset(folder)
    except ConfigError as e:
        raise _located(e, path, text, hint=f'"{as_written}"') from None
    table = {**ds.rig, "central": ds.meta.get("central")}
    return RigEntry(name, table, None, ds.root)


def _check_rig_and_method_filters(spec: dict, rigs: list[RigEntry], methods: list[str], path, text: str) -> None:
    """``suite.projection_diff_rigs`` and the rigs and methods of ``[suite.crossval]``, ``[suite.montecarlo]``
    and ``[suite.seeds]`` name the suite's own (the Monte-Carlo and seeds stages: rigs with a rig model,
    not dataset folders, since they need the truth and new poses)."""
    rig_names = [r.name for r in rigs]
    for n in spec["projection_diff_rigs"]:
        if n not in rig_names:
            e = ConfigError(f"suite.projection_diff_rigs: unknown rig {n!r}; valid: {', '.join(rig_names)}",
                            "projection_diff_rigs")
            raise _located(e, path, text, hint=f'"{n}"')
    built = [r.name for r in rigs if r.rig is not None]
    for stage, stage_rigs in (("crossval", rig_names), ("montecarlo", built), ("seeds", built)):
        for what, valid in (("rigs", stage_rigs), ("methods", methods)):
            for n in spec[stage][what]:
                if n not in valid:
                    e = ConfigError(f"suite.{stage}.{what}: unknown name {n!r}; valid: {', '.join(valid) or 'none'}",
                                    what)
                    raise _located(e, path, text, hint=f'"{n}"')


def _check_unwarp(spec: dict, rigs: list, methods: list[str], observations: list[dict], path, text: str) -> None:
    """``[suite.unwarp]``: its rig, methods and observation mode must be the suite's own."""
    unwarp = spec["unwarp"]
    if not unwarp["rig"]:
        return
    built = [r.name for r in rigs if r.rig is not None]
    if unwarp["rig"] not in built:
        e = ConfigError(f"suite.unwarp.rig: unknown rig {unwarp['rig']!r}; valid: {', '.join(built) or 'none'}",
                        "rig")
        raise _located(e, path, text, hint=f'"{unwarp["rig"]}"')
    for n in ([unwarp["noncentral"]] if unwarp["noncentral"] else []) + list(unwarp["central"]):
        if n not in methods:
            e = ConfigError(f"suite.unwarp: unknown method {n!r} (not in suite.methods); valid: {', '.join(methods)}",
                            "central")
            raise _located(e, path, text, hint=f'"{n}"')
    modes = sorted({o["mode"] for o in observations})
    if unwarp["obs_mode"] not in modes:
        e = ConfigError(f"suite.unwarp.obs_mode: {unwarp['obs_mode']!r} is not a suite observation mode; "
                        f"valid: {', '.join(modes)}", "obs_mode")
        raise _located(e, path, text, hint="obs_mode")
    for k in ("spp", "view_width", "view_height"):
        if unwarp[k] < 1:
            raise _located(ConfigError(f"suite.unwarp.{k} must be at least 1", k), path, text)
