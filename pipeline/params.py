"""One typed tree of parameters: defaults, units, ranges, TOML and ``--set``.

This is the single source of defaults.  The command line (``--config``,
``--set section.key=value``), TOML files and the app's sliders are all
generated from, or checked against, the dataclasses below.  Every field
carries ``metadata`` with ``help`` (and, where it applies, ``min``/``max``
bounds or ``choices``); units are in the names (``_m``, ``_deg``, ``_px``).

Adding a parameter: add a field with a default and ``_meta(...)`` to the
section it belongs to.  Nothing else needs to change.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from pipeline.errors import InputError, is_finite, parse_toml, read_text, short_repr, unreadable_value


def _meta(help: str, min: float | None = None, max: float | None = None,
          choices: tuple | None = None, min_exclusive: bool = False):
    return {"help": help, "min": min, "max": max, "choices": choices,
            "min_exclusive": min_exclusive}


def _f(default, help, **kw):
    return field(default=default, metadata=_meta(help, **kw))


# ----------------------------------------------------------------- sections
class _Section:
    """Each section checks its own values when built, so one made in code (``PlanningParams(via_points=
    "bogus")``, ``sample_spacing_m=0``) is refused at once, naming the key, like a TOML file's; numbers
    of numpy's types are stored as Python's.  The checks of two keys together stay in
    :meth:`Params.validate` (``--set`` may change one key of such a pair at a time)."""

    def __post_init__(self):
        sec = _SECTION_NAMES.get(type(self).__name__, type(self).__name__)
        for f in fields(self):
            name = f"{sec}.{f.name}"
            val = _coerce(getattr(self, f.name), f, name, type(self).__name__)
            _check_range(val, f, name, type(self).__name__)
            object.__setattr__(self, f.name, val)


@dataclass(frozen=True)
class StereoParams(_Section):
    algorithm: str = _f("sgbm", "correlation method: 'sgbm' (semi-global) or 'bm' (block matching)",
                        choices=("sgbm", "bm"))
    num_disparities: int = _f(128, "disparity search range in pixels (rounded up to a multiple of 16)",
                              min=16, max=512)
    min_disparity: int = _f(0, "smallest disparity searched, pixels", min=-256, max=256)
    block_size: int = _f(5, "correlation window edge in pixels (odd)", min=3, max=31)
    uniqueness_ratio: int = _f(10, "percent margin by which the best match must win (below 100: OpenCV's "
                               "SGBM dies of a floating-point exception at 100)", min=0, max=99)
    texture_threshold: int = _f(10, "StereoBM texture threshold (sum of |dI/dx| in the window)", min=0, max=1000)
    speckle_window_px: int = _f(100, "largest blob of disparity removed as a speckle, pixels", min=0, max=10000)
    speckle_range_px: float = _f(1.0, "disparity spread inside one connected blob, pixels", min=0, max=64)
    lr_check: bool = _f(True, "left-right check: invalidate pixels the right view cannot confirm (see lr_matcher)")
    lr_max_diff_px: float = _f(1.0, "largest left-right disagreement kept, pixels (lr_matcher 'bm', 'same', "
                              "'visibility')", min=0, max=64)
    lr_matcher: str = _f("bm", "how the LR check tests a left pixel: 'photometric' (the right image "
                         "warped to the left view by the left disparity and compared with the left in windows of "
                         "lr_photo_window_px: rejected where the horizontal gradients differ, beyond what the "
                         "image noise explains, by more than lr_photo_max_ratio of their sum; ~3 ms per 640x480 "
                         "frame), 'visibility' (from the left "
                         "disparity alone: rejected if a nearer pixel of its row hides its right-image point, "
                         "or its match is (partly) outside the right image, plus the edge band on the near "
                         "side of occluded holes; ~1 ms), 'bm' (the right view's disparity "
                         "from a StereoBM match of the mirrored pair, ~0.5x SGBM's time; rejects only explicit "
                         "disagreement) "
                         "or 'same' (the main algorithm again: full cost, strict check). Middlebury bad-2.0 / "
                         "no value: photometric 2.89 % / 19.1 %, visibility 2.97 % / 19.6 %, bm 3.04 % / 18.4 %. "
                         "'bm' is the default: with 'visibility' the closed-loop rover collided on a simulated "
                         "field (seed 2; mismatches that break no ordering reach the map); with 'photometric' "
                         "it grazed a ditch's end once in 120 runs (field seed 33, 2 control steps; 'bm' "
                         "none; see README)",
                         choices=("visibility", "bm", "same", "photometric"))
    lr_photo_max_ratio: float = _f(0.5, "lr_matcher 'photometric': largest window sum of |gradient difference| "
                                   "over the sum of |gradients| (both less the noise's expected share) kept; 0 = "
                                   "only matches within the expected noise, 1 = none rejected", min=0.0, max=1.0)
    lr_photo_window_px: int = _f(7, "lr_matcher 'photometric': comparison window edge in pixels (odd; an even "
                                 "value is rounded up)",
                                 min=3, max=31)
    lr_block_size: int = _f(9, "correlation window of the StereoBM right-view matcher (lr_matcher 'bm', odd)",
                            min=5, max=31)
    lr_scale: int = _f(1, "lr_matcher 'bm': the StereoBM right view is matched at 1/lr_scale resolution (s^3 "
                       "times less work; the tolerance lr_max_diff_px is scaled by it); 2 rejects far fewer "
                       "occluded pixels (35 % instead of 83 % in tests/test_stereo.py)", min=1, max=4)
    min_texture_snr: float = _f(1.25, "a window's mean horizontal gradient must exceed this many times that of "
                                "the image's own noise (robust estimate), else no value; 0 = off", min=0, max=20)
    pad_left_border: bool = _f(True, "pad the pair on the left so the leftmost num_disparities columns get "
                               "disparities too")
    border_scale: int = _f(1, "how the left border strip gets its disparities: 1 = the whole pair is padded "
                           "(full resolution), s > 1 = the strip alone is matched at 1/s horizontal resolution "
                           "(s^2 times less work for the strip, disparities s times coarser there; s = 2 put "
                           "map cells metres below the ground on the kerb demo, so it is off by default)",
                           min=1, max=4)
    edge_suppression: bool = _f(True, "invalidate a band around depth discontinuities found by edge detection")
    edge_jump_px: float = _f(2.0, "disparity jump between neighbours that counts as a discontinuity, pixels",
                             min=0.1, max=256)
    edge_band_scale: float = _f(0.5, "suppressed band half-width as a fraction of the correlation window",
                                min=0, max=4)
    sigma_disparity_px: float = _f(0.3, "disparity standard deviation of a good match, pixels",
                                   min=0.0, max=10, min_exclusive=True)
    min_range_m: float = _f(0.3, "nearest depth kept, metres", min=0)
    max_range_m: float = _f(6.0, "farthest depth kept, metres", min=0, min_exclusive=True)
    point_stride_px: int = _f(2, "keep every n-th pixel in x and y when making points", min=1, max=16)
    min_point_confidence: float = _f(0.0, "pixels whose confidence is lower make no 3-D point (the disparity "
                                     "image keeps them); 0 = every valid pixel (the default). 0.2 lowered the "
                                     "demos' elevation RMSE (passage 0.089 -> 0.082 m, and 0.103 -> 0.089 m on "
                                     "seed 7; open ground on field 0.007 -> 0.004 m), but the low-confidence "
                                     "pixels include the edges of obstacles (the distance term) and the "
                                     "closed-loop rover then touched an obstacle twice on field, seed 33",
                                     min=0, max=1)


@dataclass(frozen=True)
class ElevationParams(_Section):
    resolution_m: float = _f(0.05, "elevation-map cell size, metres", min=0.005, max=2.0)
    tile_cells: int = _f(64, "edge of one storage tile of the growing map, cells", min=8, max=1024)
    min_height_sigma_m: float = _f(0.005, "floor on one measurement's height standard deviation, metres",
                                   min=0, max=1, min_exclusive=True)
    gate_sigma: float = _f(3.0, "Mahalanobis gate: a measurement farther than this many sigmas is inconsistent",
                           min=0.5, max=100)
    agree_frames: int = _f(3, "independent agreeing frames for full veridicity", min=1, max=100)
    good_sigma_m: float = _f(0.02, "height standard deviation at which veridicity is halved, metres",
                             min=0, max=1, min_exclusive=True)
    max_points_per_frame: int = _f(400000, "points fused per frame at most (random subsample beyond)",
                                   min=1000, max=10_000_000)
    horizontal_slope: float = _f(0.3, "terrain slope assumed when a point's horizontal (along-ray) error is "
                                 "turned into height variance (penalises grazing rays)", min=0, max=5)
    independent_points: int = _f(4, "points of one frame in one cell counted as independent at most "
                                 "(stereo errors of neighbouring pixels are correlated)", min=1, max=10000)
    mixed_spread_m: float = _f(0.03, "spread of one frame's heights in a cell beyond which the cell holds two "
                               "surfaces and its upper one is kept, metres", min=0, max=5, min_exclusive=True)
    switch_frames: int = _f(2, "agreeing frames a competing taller hypothesis needs to replace a cell's estimate "
                            "(a lower one needs twice as many)", min=1, max=100)
    independent_move_m: float = _f(0.05, "camera displacement since the cell's last independent frame that makes a "
                                   "frame independent, metres (a frame this close to, and turned less than "
                                   "independent_turn_deg from, an earlier viewpoint of the drive repeats it and "
                                   "counts for no cell)", min=0)
    independent_turn_deg: float = _f(3.0, "camera rotation since the cell's last independent frame that makes a "
                                     "frame independent, degrees (see independent_move_m for a repeated "
                                     "viewpoint)", min=0, max=180)
    view_margin_m: float = _f(0.10, "a frame counts toward a cell's veridicity only where the camera's view "
                              "reached at least this far above the cell's points (their clearance below the "
                              "rays of the image's top edge): nearer that edge a surface rising just beyond "
                              "a point is out of view, so such a measurement sets the height but confirms "
                              "nothing; 0 = off", min=0, max=5)
    motion_var_per_m: float = _f(1e-5, "height variance added to a cell per metre the camera travelled since its "
                                 "last update (pose drift), m^2/m", min=0, max=1)
    free_space_carving: bool = _f(True, "drop the points of a frame that lie above the same frame's rays to a "
                                  "surface just beyond them (space the camera saw through: depth noise pushed "
                                  "them off a face or rim)")
    carve_reach_cells: int = _f(3, "cells of range (of resolution_m) beyond a point whose rays may carve it",
                                min=1, max=100)
    carve_low_sigma: float = _f(2.5, "the low rays of a bin are its mean ray slope plus this many standard "
                                "deviations (capped at its steepest ray)", min=0, max=10)
    carve_density_ratio: float = _f(0.5, "a bin carves a point only if it holds at least this fraction of the "
                                    "points of the point's own bin (a surface, not a noise tail)", min=0, max=100)
    carve_tol_m: float = _f(0.02, "height a point must exceed the low rays above its range by (plus twice its "
                            "own height sigma) to be dropped, metres", min=0, max=1)
    carve_min_points: int = _f(3, "points a range bin needs before its rays carve (isolated stray points carve "
                               "nothing)", min=1, max=1000)
    carve_occluded_reach_cells: int = _f(0, "cells of range (of resolution_m) nearer than a point whose surface "
                                         "may hide it: a point whose ray a denser nearer surface reaches above "
                                         "is dropped (depth noise pushed it behind a face); 0 = off (the "
                                         "default: 3 lowered the demos' RMSE by 1-6 % but the closed-loop "
                                         "rover then grazed an obstacle once on kerb, seed 34)",
                                         min=0, max=100)


@dataclass(frozen=True)
class TerrainParams(_Section):
    cell_size_m: float = _f(0.20, "chessboard cell size, metres (a multiple of elevation.resolution_m)",
                            min=0, max=5.0, min_exclusive=True)
    h_max_m: float = _f(0.10, "tallest obstacle the rover can pass: a height this far from the cell plane "
                        "makes the cell an obstacle, metres", min=0, max=2.0, min_exclusive=True)
    max_slope_deg: float = _f(20.0, "steepest best-fit plane the rover can climb, degrees", min=0, max=89.0,
                              min_exclusive=True)
    max_step_m: float = _f(0.08, "largest height step between neighbouring free cells (connection condition), "
                           "metres", min=0, max=2.0, min_exclusive=True)
    min_veridicity: float = _f(0.5, "veridicity at or above which a cell's measures are good", min=0, max=1)
    min_known_fraction: float = _f(0.4, "fraction of a cell's map cells that must be known, else unknown",
                                   min=0, max=1, min_exclusive=True)
    robust_fit: bool = _f(True, "refit each cell's plane to its lower part (points more than h_max/2 above "
                          "the plane left out), so the plane is the ground and the residual the obstacle")
    obstacle_footprint: str = _f("points", "what an obstacle cell marks occupied: 'points' (only its map cells "
                                 "h_max or more from the ground plane, plus its unknown ones) or 'cell' "
                                 "(the whole cell)", choices=("points", "cell"))


@dataclass(frozen=True)
class PlanningParams(_Section):
    robot_radius_m: float = _f(0.25, "obstacle inflation radius, metres", min=0, max=5.0)
    sight_distance_m: float = _f(0.5, "distance kept from the unknown frontier for an auxiliary point, metres",
                                 min=0, max=20.0)
    via_points: str = _f("funnel", "via-point rule: 'greedy' (closest to the previous via-point, as the "
                         "method states) or 'funnel' (string-pulling over the same borders)",
                         choices=("greedy", "funnel"))
    sample_spacing_m: float = _f(0.05, "largest distance between path samples, metres", min=0.001, max=0.05)
    footprint_known: bool = _f(True, "the footprint at every pose the robot has occupied is known traversable")
    start_escape_m: float = _f(0.5, "a start inside an obstacle margin escapes straight to the nearest free cell "
                               "when it is at most this far, metres", min=0, max=5.0)


@dataclass(frozen=True)
class ExploreParams(_Section):
    max_linear_speed_mps: float = _f(0.4, "rover top speed, m/s", min=0, max=5, min_exclusive=True)
    max_angular_speed_radps: float = _f(1.0, "rover top turn rate, rad/s", min=0, max=10, min_exclusive=True)
    capture_every_m: float = _f(0.3, "capture a new stereo frame after driving this far, metres",
                                min=0.01, max=10)
    lookahead_m: float = _f(0.3, "pure-pursuit look-ahead distance, metres", min=0.01, max=5)
    control_dt_s: float = _f(0.1, "control step, seconds", min=0.001, max=1)
    max_cycles: int = _f(150, "plan-drive cycles before giving up (budget; per leg: a new goal from where the "
                         "rover stands starts a new count)", min=1, max=10000)
    max_run_frames: int = _f(600, "stereo pairs one run keeps at most, over all its legs (each is kept for "
                             "saving the run: 0.6 MB per 640x480 pair); the run then ends 'budget' and must "
                             "start over", min=1, max=100000)
    goal_tolerance_m: float = _f(0.15, "distance to the goal that counts as arrival, metres", min=0.01, max=5)
    turn_in_place_deg: float = _f(50.0, "heading error to the look-ahead point above which the rover turns "
                                  "in place, degrees", min=1, max=180)
    start_apron_m: float = _f(0.6, "cold start: the strip this far straight ahead of the start pose (the "
                              "camera's blind zone) is assumed traversable, metres; 0 disables", min=0, max=5)
    max_no_path_cycles: int = _f(3, "consecutive no_path plans after a look-around that end the run",
                                 min=1, max=100)
    max_time_s: float = _f(900.0, "simulated time budget, seconds (per leg)", min=1, max=1e6)
    retarget_m: float = _f(0.25, "a new plan whose target moved more than this replaces a still-free path, "
                           "metres", min=0, max=10)
    guard_fraction: float = _f(1.0, "the rover stops before a step that brings a mapped raw obstacle within "
                               "this fraction of robot_radius_m (plus half a map cell)", min=0, max=2)
    start_scan_deg: float = _f(5.0, "cold start: capture at the start heading and this far to either side "
                               "(three views, so the first map already has agreeing frames), degrees; 0 disables",
                               min=0, max=90)
    look_scan_deg: float = _f(5.0, "an in-place look (toward the goal at an auxiliary point, aside, around): "
                              "capture at the look heading and this far to either side, so what it shows is "
                              "seen in agreeing frames (one frame leaves it poorly measured), degrees; "
                              "0: one capture (an in-place turn stops within 2 deg: use at least 3)",
                              min=0, max=90)
    exhausted_radius_m: float = _f(0.6, "unknown space this close to an auxiliary point that was reached, looked "
                                   "from and proposed again stops being a frontier, metres", min=0, max=20)
    safety_margin_m: float = _f(0.08, "the loop maps and plans with planning.robot_radius_m plus this margin "
                                "(grazing plans), metres", min=0, max=2)
    comfort_m: float = _f(0.1, "where the map has room the loop's route keeps this much more clearance from "
                          "mapped obstacles and unknown space than safety_margin_m, or half of it over the whole "
                          "route when that route is refused (a passage too narrow for it, or a detour longer "
                          "than comfort_max_detour) (the same start and target, "
                          "planned again on the narrower free space; ends within twice this of the rover or "
                          "the target are exempt), metres; 0 disables", min=0, max=2)
    comfort_max_detour: float = _f(0.25, "the roomier route is taken only when it is at most this fraction longer "
                                   "than the plain one", min=0, max=10)
    camera_scale: float = _f(1.0, "the explorer renders (and matches) its simulated camera at this fraction of "
                             "the default 640x480, focal lengths scaled alike (same field of view)", min=0.1, max=2)
    back_off_m: float = _f(0.15, "when the guard blocks the same step twice the rover reverses this far "
                           "(guarded) before replanning, metres", min=0, max=2)
    frontier_switch_m: float = _f(0.25, "the loop drives toward a frontier cell instead of the planner's auxiliary "
                                  "point when the cell's rover->cell->goal cost on the optimistic map (unknown "
                                  "counted free) is lower by this much, metres", min=0, max=100)
    unknown_margin_m: float = _f(0.2, "margin kept from unknown and poorly measured free map cells (instead of "
                                 "safety_margin_m, when larger; poorly measured obstacle cells standing up "
                                 "from their free neighbours keep safety_margin_m): an unseen edge such as a "
                                 "ditch rim can lie anywhere inside the neighbouring chessboard cell (0.2 m is the default "
                                 "terrain.cell_size_m; it does not follow that setting: raise it with larger cells), "
                                 "metres",
                                 min=0, max=2)
    goal_looks: int = _f(0, "places (auxiliary points looked from, out of sight from there, with no mapped "
                         "obstacle between them and the goal, within sight_distance_m + exhausted_radius_m of "
                         "the goal) after which unknown or poorly measured ground within the robot radius "
                         "(plus a map cell) of the goal ends the run no_path: it cannot be measured from where "
                         "the rover can go; 0 never (the default: with 2, kerb seed 204 ended no_path 0.88 m "
                         "from a reachable goal, beside a poorly measured patch of flat ground; the field seed 0 goal it was "
                         "made for ends no_path only with comfort_m = 0)",
                         min=0, max=100)
    goal_obstacle_cycles: int = _f(3, "consecutive cycles the map must show the goal's own map cell as a "
                                   "well-measured obstacle (an obstacle point or a steep cell of a red chessboard "
                                   "cell) before the run ends no_path: with goal_tolerance_m below robot_radius_m "
                                   "every arrival pose's footprint would cover it", min=1, max=1000)
    enclosed_cycles: int = _f(3, "consecutive cycles the optimistic map (unknown counted free) must show the "
                              "goal enclosed by well-measured obstacles before that overrules the planner's "
                              "auxiliary point with no_path", min=1, max=1000)
    perception: str = _f("stereo", "explore's perception: 'stereo' (match the rendered pair) or 'truth' "
                         "(the renderer's true disparity)", choices=("stereo", "truth"))


@dataclass(frozen=True)
class Params:
    stereo: StereoParams = field(default_factory=StereoParams)
    elevation: ElevationParams = field(default_factory=ElevationParams)
    terrain: TerrainParams = field(default_factory=TerrainParams)
    planning: PlanningParams = field(default_factory=PlanningParams)
    explore: ExploreParams = field(default_factory=ExploreParams)

    # ------------------------------------------------------------ building
    @classmethod
    def defaults(cls) -> "Params":
        return cls()

    @classmethod
    def load(cls, config: str | Path | None = None, overrides: list[str] | None = None) -> "Params":
        """Defaults, then a TOML file, then ``section.key=value`` overrides; validated."""
        p = cls()
        file_keys: set[str] = set()
        if config is not None:
            tree = read_toml(config)
            p = p.merged(tree, source=str(config))
            file_keys = {f"{sec}.{k}" for sec, keys in tree.items() if isinstance(keys, dict) for k in keys}
        set_keys = set()
        for item in overrides or []:
            p = p.with_override(item)
            set_keys.add(item.split("=", 1)[0].strip())
        try:
            p.validate(source="--set" if overrides else str(config) if config else "defaults")
        except InputError as e:
            # checks of two keys together (cell size and resolution, the range limits) run on the final
            # values, as --set may complete the file; the error is --set's if it set one of the keys the
            # check involves, else the file's
            keys = _CHECKED_TOGETHER.get(e.field, {e.field})
            if config is not None and overrides and not keys & set_keys and keys & file_keys:
                raise InputError(str(config), e.field, e.problem) from None
            raise
        return p

    def merged(self, tree: dict, source: str = "config") -> "Params":
        """A copy with the values of a nested dict (as read from TOML) applied."""
        if not isinstance(tree, dict):
            raise InputError(source, None, "expected a table of sections")
        secs = {f.name: f for f in fields(self)}
        new = {}
        for sec_name, sec_val in tree.items():
            if sec_name not in secs:
                raise InputError(source, sec_name, f"unknown section; known: {', '.join(secs)}")
            if not isinstance(sec_val, dict):
                raise InputError(source, sec_name, "expected a table of keys")
            section = new.get(sec_name, getattr(self, sec_name))
            kfields = {f.name: f for f in fields(section)}
            changes = {}
            for key, val in sec_val.items():
                if key not in kfields:
                    raise InputError(source, f"{sec_name}.{key}",
                                     f"unknown key; known in [{sec_name}]: {', '.join(kfields)}")
                changes[key] = _coerce(val, kfields[key], f"{sec_name}.{key}", source)
            try:
                new[sec_name] = replace(section, **changes)
            except InputError as e:          # (the section's own check: the error is the file's)
                raise InputError(source, e.field, e.problem) from None
        return replace(self, **new)

    def with_override(self, item: str, source: str = "--set") -> "Params":
        """Apply one ``section.key=value`` string (value parsed as TOML, else as text)."""
        if "=" not in item:
            raise InputError(source, item, "expected section.key=value")
        path, raw = item.split("=", 1)
        path = path.strip()
        if path.count(".") != 1:
            raise InputError(source, path, "expected section.key (one dot)")
        sec, key = path.split(".")
        try:
            val = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            val = raw.strip()
        except (RecursionError, ValueError) as e:
            raise InputError(source, path, f"cannot read the value: {unreadable_value(e) or e}") from None
        if isinstance(val, float) and val in (float("inf"), float("-inf")) and "inf" not in raw.lower():
            # (TOML reads 1e999 as inf: name what was typed, not what it became)
            raise InputError(source, path, f"expected a finite number, got {short_repr(raw.strip())}, beyond the "
                                           f"range of a float (about 1.8e308)")
        return self.merged({sec: {key: val}}, source=source)

    def set(self, section: str, key: str, value) -> "Params":
        """A validated copy with one value changed (for the app's controls)."""
        p = self.merged({section: {key: value}}, source="parameter")
        p.validate(source="parameter")
        return p

    # ---------------------------------------------------------- checking
    def validate(self, source: str = "config") -> None:
        """Raise :class:`InputError` naming the key of any impossible value."""
        for sec in fields(self):
            section = getattr(self, sec.name)
            for f in fields(section):
                _check_range(getattr(section, f.name), f, f"{sec.name}.{f.name}", source)
        ratio = self.terrain.cell_size_m / self.elevation.resolution_m
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise InputError(source, "terrain.cell_size_m",
                             f"{self.terrain.cell_size_m} m is not a whole multiple of "
                             f"elevation.resolution_m = {self.elevation.resolution_m} m")
        if round(ratio) < 2:        # (one height per cell: no plane, every cell unknown and nothing planned)
            raise InputError(source, "terrain.cell_size_m",
                             f"{self.terrain.cell_size_m} m holds one map cell of elevation.resolution_m = "
                             f"{self.elevation.resolution_m} m, too few for a plane: at least 2 a side")
        if self.stereo.block_size % 2 == 0:
            raise InputError(source, "stereo.block_size", f"must be odd, got {self.stereo.block_size}")
        if self.stereo.max_range_m <= self.stereo.min_range_m:
            raise InputError(source, "stereo.max_range_m",
                             f"must exceed stereo.min_range_m = {self.stereo.min_range_m}")

    @property
    def cell_factor(self) -> int:
        """Map cells along one edge of a chessboard cell."""
        return int(round(self.terrain.cell_size_m / self.elevation.resolution_m))

    # ------------------------------------------------------------ output
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_toml(self, comments: bool = False) -> str:
        """The whole tree as TOML text (round-trips through :meth:`load`); ``comments`` adds each key's help."""
        lines = []
        for sec in fields(self):
            lines.append(f"[{sec.name}]")
            section = getattr(self, sec.name)
            for f in fields(section):
                if comments and f.metadata.get("help"):
                    lines.append(f"# {f.metadata['help']}")
                lines.append(f"{f.name} = {_toml_value(getattr(section, f.name))}")
            lines.append("")
        return "\n".join(lines)


def describe() -> list[tuple[str, str, Any, dict]]:
    """Every parameter as (section, key, default, metadata), for GUIs and docs."""
    out = []
    d = Params()
    for sec in fields(d):
        section = getattr(d, sec.name)
        for f in fields(section):
            out.append((sec.name, f.name, getattr(section, f.name), dict(f.metadata)))
    return out


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    return parse_toml(read_text(path, "configuration"), path)


# ------------------------------------------------------------ helpers
def _coerce(val, f: dataclasses.Field, name: str, source: str):
    typ = f.type if isinstance(f.type, type) else {"float": float, "int": int, "bool": bool, "str": str}[f.type]
    if type(val).__module__ == "numpy" and hasattr(val, "item") and getattr(val, "ndim", 1) == 0:
        val = val.item()                # (numpy's scalars, e.g. from arithmetic on arrays, as Python's)
    if typ is bool:
        if isinstance(val, bool):
            return val
        if isinstance(val, str) and val.lower() in ("true", "false"):
            return val.lower() == "true"
        raise InputError(source, name, f"expected true or false, got {val!r}")
    if typ is int:
        if isinstance(val, bool) or not (isinstance(val, int) or (isinstance(val, float) and val.is_integer())):
            raise InputError(source, name, f"expected a whole number, got {val!r}")
        return int(val)
    if typ is float:
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise InputError(source, name, f"expected a number, got {val!r}")
        if not is_finite(val):
            raise InputError(source, name, f"expected a finite number, got {short_repr(val)}")
        return float(val)
    if typ is str:
        if not isinstance(val, str):
            raise InputError(source, name, f"expected text, got {val!r}")
        return val
    raise TypeError(f"unsupported parameter type {typ}")  # pragma: no cover


#: the section each dataclass is in :class:`Params`
_SECTION_NAMES = {"StereoParams": "stereo", "ElevationParams": "elevation", "TerrainParams": "terrain",
                  "PlanningParams": "planning", "ExploreParams": "explore"}

#: the keys each check of :meth:`Params.validate` on two keys involves (by the key it names)
_CHECKED_TOGETHER = {"terrain.cell_size_m": {"terrain.cell_size_m", "elevation.resolution_m"},
                     "stereo.max_range_m": {"stereo.max_range_m", "stereo.min_range_m"}}


def _check_range(val, f: dataclasses.Field, name: str, source: str):
    m = f.metadata
    if m.get("choices") is not None and val not in m["choices"]:
        raise InputError(source, name, f"must be one of {', '.join(map(str, m['choices']))}; got {short_repr(val)}")
    if isinstance(val, bool) or isinstance(val, str):
        return
    lo, hi = m.get("min"), m.get("max")
    if lo is not None:
        if m.get("min_exclusive") and not val > lo:
            raise InputError(source, name, f"must be greater than {lo}; got {short_repr(val)}")
        if not val >= lo:
            raise InputError(source, name, f"must be at least {lo}; got {short_repr(val)}")
    if hi is not None and not val <= hi:
        raise InputError(source, name, f"must be at most {hi}; got {short_repr(val)}")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)
