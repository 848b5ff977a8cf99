"""The parameter tree: defaults, TOML, --set overrides and refusals naming the key."""

import pytest

from pipeline.errors import InputError
from pipeline.params import Params, describe


def test_defaults_match_the_small_rover():
    p = Params()
    assert p.planning.robot_radius_m == 0.25
    assert p.terrain.h_max_m == 0.10
    assert p.terrain.max_slope_deg == 20.0
    assert p.terrain.max_step_m == 0.08
    assert p.elevation.resolution_m == 0.05
    assert p.terrain.cell_size_m == 0.20
    assert p.planning.sight_distance_m == 0.5
    assert p.cell_factor == 4


def test_contract_keys_exist():
    keys = {f"{s}.{k}" for s, k, _, _ in describe()}
    for key in ("elevation.resolution_m", "terrain.cell_size_m", "terrain.h_max_m", "terrain.max_slope_deg",
                "terrain.max_step_m", "terrain.min_veridicity", "planning.robot_radius_m",
                "planning.sight_distance_m"):
        assert key in keys


def test_toml_and_overrides(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[terrain]\nh_max_m = 0.2\nmax_slope_deg = 15\n[planning]\nvia_points = 'greedy'\n")
    p = Params.load(cfg, ["terrain.h_max_m=0.15", "stereo.lr_check=false"])
    assert p.terrain.h_max_m == 0.15          # --set wins over the file
    assert p.terrain.max_slope_deg == 15.0    # int in TOML becomes float
    assert p.planning.via_points == "greedy"
    assert p.stereo.lr_check is False


def test_a_toml_file_with_a_byte_order_mark_loads(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b"\xef\xbb\xbf[terrain]\nh_max_m = 0.2\n")
    assert Params.load(cfg, []).terrain.h_max_m == 0.2


def test_toml_round_trip(tmp_path):
    p = Params().set("terrain", "h_max_m", 0.123)
    f = tmp_path / "p.toml"
    f.write_text(p.to_toml())
    assert Params.load(f) == p


@pytest.mark.parametrize("override, key", [
    ("terrain.cell_size_m=0.23", "terrain.cell_size_m"),      # not a multiple of the map cell
    ("terrain.h_max_m=-0.1", "terrain.h_max_m"),              # negative size
    ("elevation.resolution_m=0", "elevation.resolution_m"),
    ("planning.robot_radius_m=-1", "planning.robot_radius_m"),
    ("terrain.max_slope_deg=95", "terrain.max_slope_deg"),
    ("terrain.nope=1", "terrain.nope"),                       # unknown key
    ("nosuch.key=1", "nosuch"),                               # unknown section
    ("terrain.h_max_m=tall", "terrain.h_max_m"),              # wrong type
    ("stereo.block_size=2.5", "stereo.block_size"),
    ("stereo.lr_check=3", "stereo.lr_check"),
    ("planning.via_points=zigzag", "planning.via_points"),    # not a choice
    ("terrain.h_max_m", "terrain.h_max_m"),                   # no value
])
def test_bad_values_are_refused_naming_the_key(override, key):
    with pytest.raises(InputError) as e:
        Params.load(overrides=[override])
    assert key in str(e.value)
    assert "\n" not in str(e.value)


def test_bad_toml_file_names_the_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[terrain\nh_max_m = 1")
    with pytest.raises(InputError, match="bad.toml"):
        Params.load(f)
    f.write_text("[terrain]\nh_max_m = '0.1'\n")
    with pytest.raises(InputError, match=r"bad.toml: terrain.h_max_m"):
        Params.load(f)
    with pytest.raises(InputError, match="not found"):
        Params.load(tmp_path / "missing.toml")


@pytest.mark.parametrize("reader, what", [
    (lambda p: Params.load(p), "configuration"),
    (lambda p: __import__("pipeline.importers.calib", fromlist=["x"]).read_calib(p), "calibration"),
    (lambda p: __import__("pipeline.importers.folder", fromlist=["x"]).read_poses(p, 1, None), "poses"),
])
def test_unreadable_user_files_name_the_file_and_their_role(tmp_path, reader, what):
    """Missing and undecodable files give one line naming the file and what it was for."""
    with pytest.raises(InputError, match=rf"missing\.txt: {what} file not found"):
        reader(tmp_path / "missing.txt")
    bad = tmp_path / "latin1.txt"
    bad.write_bytes(b"caf\xe9 = 1\n")
    with pytest.raises(InputError, match=rf"latin1\.txt: cannot read {what}: .*utf-8") as e:
        reader(bad)
    assert "\n" not in str(e.value)


def test_checks_of_two_keys_blame_who_set_them(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[elevation]\nresolution_m = 0.07\n")
    with pytest.raises(InputError, match=r"c\.toml: terrain\.cell_size_m"):   # an unrelated --set
        Params.load(cfg, ["terrain.h_max_m=0.2"])
    cfg.write_text("[terrain]\ncell_size_m = 0.25\n")
    with pytest.raises(InputError, match=r"^--set: terrain\.cell_size_m"):   # --set made it wrong
        Params.load(cfg, ["elevation.resolution_m=0.1"])
    cfg.write_text("[stereo]\nmax_range_m = 10.0\n")
    with pytest.raises(InputError, match=r"^--set: stereo\.max_range_m"):
        Params.load(cfg, ["stereo.min_range_m=20"])


@pytest.mark.parametrize("section, kw, key", [
    ("PlanningParams", {"via_points": "bogus"}, "planning.via_points"),
    ("PlanningParams", {"sample_spacing_m": 0}, "planning.sample_spacing_m"),
    ("PlanningParams", {"robot_radius_m": float("nan")}, "planning.robot_radius_m"),
    ("PlanningParams", {"robot_radius_m": "0.3"}, "planning.robot_radius_m"),
    ("StereoParams", {"num_disparities": 8}, "stereo.num_disparities"),
    ("TerrainParams", {"h_max_m": -0.1}, "terrain.h_max_m"),
    ("ExploreParams", {"max_linear_speed_mps": 0}, "explore.max_linear_speed_mps"),
    ("ElevationParams", {"resolution_m": True}, "elevation.resolution_m"),
])
def test_a_section_built_in_code_refuses_what_a_file_would(section, kw, key):
    import pipeline.params as P
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        getattr(P, section)(**kw)


def test_a_section_stores_numpy_numbers_as_python_s_and_a_file_s_bad_value_names_the_file(tmp_path):
    import numpy as np

    from pipeline.params import ExploreParams, PlanningParams
    p = PlanningParams(robot_radius_m=np.float32(0.5), footprint_known=np.bool_(False))
    assert type(p.robot_radius_m) is float and p.robot_radius_m == 0.5 and p.footprint_known is False
    assert type(ExploreParams(max_cycles=np.int64(7)).max_cycles) is int
    f = tmp_path / "bad.toml"
    f.write_text('[planning]\nvia_points = "bogus"\n')
    with pytest.raises(InputError, match=r"^\S*bad\.toml: planning\.via_points: must be one of"):
        Params.load(f)


def test_a_file_s_value_out_of_range_is_the_file_s_error_even_when_set_overrides_it(tmp_path):
    """Each value is checked where it is read: a file's impossible value is refused naming the file,
    whatever ``--set`` would have made of it (only the checks of two keys together wait for the final
    values)."""
    f = tmp_path / "p.toml"
    f.write_text("[terrain]\nh_max_m = 50\n")
    with pytest.raises(InputError, match=r"p\.toml: terrain\.h_max_m: must be at most 2\.0; got 50\.0"):
        Params.load(f, ["terrain.h_max_m=0.2"])


def test_a_chessboard_cell_of_one_map_cell_is_refused():
    """One height per chessboard cell fits no plane: every cell came out unknown and nothing could be
    planned, without a word (QA)."""
    with pytest.raises(InputError, match=r"--set: terrain\.cell_size_m: 0\.05 m holds one map cell .* at least 2"):
        Params.load(None, ["terrain.cell_size_m=0.05"])
    assert Params.load(None, ["terrain.cell_size_m=0.1"]).cell_factor == 2


def test_an_integer_too_large_for_a_float_is_refused_in_toml_and_set(tmp_path):
    """A 401-digit h_max_m in a TOML file or --set was a traceback (OverflowError) and exit 1."""
    big = "1" + "0" * 400
    f = tmp_path / "big.toml"
    f.write_text(f"[terrain]\nh_max_m = {big}\n")
    with pytest.raises(InputError, match=r"big.toml: terrain.h_max_m: expected a finite number, got 1000.*401 char"):
        Params.load(f)
    with pytest.raises(InputError, match=r"--set: terrain.h_max_m: expected a finite number"):
        Params.load(None, [f"terrain.h_max_m={big}"])


def test_a_set_value_beyond_a_float_s_range_is_named_as_typed():
    """--set terrain.h_max_m=1e999 said "got inf", a value nobody typed; an explicit inf still says inf."""
    with pytest.raises(InputError, match=r"--set: terrain.h_max_m: expected a finite number, got '?-?1e999'?, "
                                         r"beyond the range of a float"):
        Params.load(None, ["terrain.h_max_m=1e999"])
    with pytest.raises(InputError, match=r"beyond the range of a float"):
        Params.load(None, ["terrain.h_max_m=-1e999"])
    with pytest.raises(InputError, match=r"--set: terrain.h_max_m: expected a finite number, got inf$"):
        Params.load(None, ["terrain.h_max_m=inf"])


def test_numbers_of_more_digits_than_python_reads_and_deep_nesting_are_refused_in_toml_and_set(tmp_path):
    """5000 digits (Python's int-from-text limit is 4300) and 100,000 nested arrays were ValueError and
    RecursionError tracebacks, which the app showed with no file name."""
    f = tmp_path / "p.toml"
    f.write_text("[terrain]\nh_max_m = " + "1" * 5000 + "\n")
    with pytest.raises(InputError, match=r"p.toml: not valid TOML: a whole number of more than 4300 digits"):
        Params.load(f)
    f.write_text("[terrain]\nh_max_m = " + "[" * 100000 + "]" * 100000 + "\n")
    with pytest.raises(InputError, match=r"p.toml: not valid TOML: nested too deeply"):
        Params.load(f)
    with pytest.raises(InputError, match=r"--set: terrain.h_max_m: cannot read the value: a whole number of more"):
        Params.load(None, ["terrain.h_max_m=" + "1" * 5000])
    with pytest.raises(InputError, match=r"--set: terrain.h_max_m: cannot read the value: nested too deeply"):
        Params.load(None, ["terrain.h_max_m=" + "[" * 3000 + "]" * 3000])
    # an out-of-range whole number is shown cut, not in its 401 digits
    with pytest.raises(InputError, match=r"stereo.block_size: must be at most 31; got 1000.*\(401 characters\)$"):
        Params.load(None, ["stereo.block_size=1" + "0" * 400])
