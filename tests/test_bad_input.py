"""Bad input, clear errors: every command refuses what cannot work with exit status 2, one line
on stderr that names what and where (the key, the value, the range), no traceback, within
seconds; a closed output pipe ends quietly; progress lines fit their output."""

from __future__ import annotations

import dataclasses
import io
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from hil.cli import main
from hil.run.processes import run_processes
from hil.run.progress import ProgressLine
from hil.run.sim import simulate
from hil.scenario.load import SECTIONS, ScenarioError, load_scenario
from hil.transport.spec import BusConfigError, resolve_bus

TIMEOUT_S = 60  # a bound on every command; the bad input ones end in about a second


def _hil(*args: str, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """The real command, bounded in time."""
    return subprocess.run(
        [sys.executable, "-m", "hil", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _refused(capsys, argv: list[str]) -> str:
    """Run `hil argv` in this process: exit status 2 and one line on stderr (returned)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count("\n") == 1, err
    return err


# -- scenario values: finite and within a physical range ---------------------------------------
@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("run.duration_s=inf", "run.duration_s must be in [0.01, 3600], got inf"),
        ("run.duration_s=1e9", "run.duration_s must be in [0.01, 3600], got 1000000000.0"),
        ("run.duration_s=nan", "run.duration_s must be in [0.01, 3600], got nan"),
        ("vehicle.mass_kg=1e30", "vehicle.mass_kg must be in [300, 40000], got 1e+30"),
        ("vehicle.mass_kg=1", "vehicle.mass_kg must be in [300, 40000], got 1.0"),
        (
            "noise.crank_speed_std_rad_s=1e9",
            "noise.crank_speed_std_rad_s must be in [0, 10], got 1000000000.0",
        ),
        ("road.grade_pct=60", "road.grade_pct must be in [-50, 50], got 60.0"),
        ("engine.inertia_kg_m2=0", "engine.inertia_kg_m2 must be in [0.02, 10], got 0.0"),
        ("actuator.time_constant_s=10", "actuator.time_constant_s must be in [0, 1], got 10.0"),
        ("actuator.rate_limit_mm_s=1e12", "actuator.rate_limit_mm_s must be in [1, 10000]"),
        ("driver.n_launches=100000", "driver.n_launches must be in [1, 1000], got 100000"),
        ("run.seed=-1", "run.seed must be in [0, 4294967295], got -1"),
        ("run.seed=99999999999", "run.seed must be in [0, 4294967295], got 99999999999"),
        ("tcu.vehicle_mass_kg=1e30", "tcu.vehicle_mass_kg must be in [300, 40000], got 1e+30"),
        ("tcu.mpc.prediction_horizon=1000", "tcu.mpc.prediction_horizon must be in [1, 100]"),
        ("ecu.torque_rate_max_nm=1e9", "ecu.torque_rate_max_nm must be in [0.1, 5000]"),
        (
            "clutch.close_point_mm=12",
            "clutch.close_point_mm must be at most actuator.position_max_mm=10.0",
        ),
        (
            "actuator.position_min_mm=2,actuator.initial_position_mm=2",
            "clutch.open_threshold_mm must be at least actuator.position_min_mm=2.0",
        ),
    ],
)
def test_out_of_range_values_are_refused_naming_key_value_and_range(
    capsys, tmp_path, override, fragment
) -> None:
    out = tmp_path / "never"
    sets = [arg for item in override.split(",") for arg in ("--set", item)]
    err = _refused(capsys, ["sim", "launch_flat", *sets, "--out", str(out)])
    assert fragment in err, err
    assert "launch_flat.toml" in err and all(item in err for item in override.split(","))
    assert not out.exists(), "a refused scenario leaves no run folder"


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["sim", "--seed", "4294967296"], "argument --seed: must be in [0, 4294967295], got"),
        (["bench", "--seed", "-2"], "argument --seed: must be in [0, 4294967295], got -2"),
        (["sim", "--seed", "x"], "argument --seed: expected an integer, got 'x'"),
        (["monitor", "--duration", "-1"], "argument --duration: must be in [0.001, 10000000]"),
        (["monitor", "--count", "1.5"], "argument --count: expected an integer, got '1.5'"),
        (["selftest", "--cycles", "0"], "argument --cycles: must be in [1, 100000], got 0"),
        (["node", "ecu", "--idle-timeout", "nan"], "argument --idle-timeout: must be in [0.1,"),
    ],
)
def test_numeric_options_are_checked_by_the_parser(capsys, argv, fragment) -> None:
    """The option's range (a seed: that of run.seed), refused before anything starts."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err, err


def test_an_out_folder_that_cannot_be_made_is_refused(capsys, tmp_path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    err = _refused(capsys, ["sim", "--set", "run.duration_s=0.1", "--out", str(blocker / "sub")])
    assert f"--out {blocker / 'sub'}: cannot make the run folder: Not a directory" in err


@pytest.mark.slow
def test_the_hanging_and_overflowing_durations_end_within_seconds_as_real_commands(
    tmp_path, udp_spec
) -> None:
    """What hung (1e9 s) or raised OverflowError (inf) before: the real commands, bounded."""
    for command in ("sim", "run", "node"):
        for value in ("1e9", "inf"):
            args = [command] + (["ecu"] if command == "node" else []) + ["launch_flat"]
            args += ["--set", f"run.duration_s={value}"]
            if command != "node":
                args += ["--out", str(tmp_path / f"{command}-{value}")]
            if command != "sim":
                args += udp_spec.to_cli_args()  # never opened: the scenario is refused first
            done = _hil(*args)
            assert done.returncode == 2, (args, done.stderr)
            assert "Traceback" not in done.stderr, done.stderr
            assert "run.duration_s must be in [0.01, 3600]" in done.stderr, done.stderr


def _ranged_classes() -> list[type]:
    """Every parameter dataclass a scenario reaches (sections and their sub-tables)."""
    seen: list[type] = []

    def visit(cls: type) -> None:
        if cls in seen:
            return
        seen.append(cls)
        for tp in typing.get_type_hints(cls).values():
            if dataclasses.is_dataclass(tp):
                visit(tp)

    for cls in SECTIONS.values():
        visit(cls)
    return [cls for cls in seen if hasattr(cls, "RANGES")]


def _beyond(default: object, high: float, as_int: bool) -> object:
    """A value above the range: for a tuple, its first number replaced (same shape)."""
    bad = int(high) * 10 + 1 if as_int else high * 10 + 1.0
    if isinstance(default, tuple):
        if not default:
            return (bad,)
        first, *rest = default
        return (_beyond(first, high, as_int), *rest)
    return bad


def test_every_section_has_ranges_listed_in_its_docstring() -> None:
    classes = _ranged_classes()
    names = {cls.__name__ for cls in classes}
    for expected in ("VehicleParams", "NoiseParams", "RunParams", "EcuParams", "TcuParams"):
        assert expected in names
    for cls in classes:
        for name, (low, high) in cls.RANGES.items():
            assert f"- {name}: [" in cls.__doc__, (cls.__name__, name)
            assert low < high


@pytest.mark.parametrize("cls", _ranged_classes(), ids=lambda c: c.__name__)
def test_a_value_beyond_each_range_is_refused_naming_the_field(cls) -> None:
    defaults = cls()
    hints = typing.get_type_hints(cls)
    for name, (_, high) in cls.RANGES.items():
        default = getattr(defaults, name)
        bad = _beyond(default, high, hints[name] is int)
        with pytest.raises(ValueError, match=f"{name}.* must "):
            cls(**{name: bad})


def test_the_shipped_scenarios_are_within_every_range() -> None:
    for name in ("launch_flat", "launch_uphill", "repeated_launches"):
        load_scenario(name)


# -- files that are not what they should be ------------------------------------------------------
def test_a_binary_scenario_file_is_refused_with_the_reason(capsys, tmp_path) -> None:
    path = tmp_path / "binary.toml"
    data = b"[run]\nduration_s = 1.0\n\x96\xff\x00 garbage"
    path.write_bytes(data)
    err = _refused(capsys, ["sim", str(path), "--out", str(tmp_path / "x")])
    offset = data.index(b"\x96")
    assert f"binary.toml: not a TOML text file: byte 0x96 at offset {offset} is not UTF-8" in err
    with pytest.raises(ScenarioError, match="not a TOML text file"):
        load_scenario(path)


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    """A 2 s `hil sim` bus log (about 2200 frames)."""
    folder = tmp_path_factory.mktemp("short")
    simulate(load_scenario("launch_flat", ["run.duration_s=2"]), folder)
    return folder / "bus.log"


def test_decode_reports_a_line_with_bad_bytes_and_decodes_every_other(
    capsys, short_log, tmp_path
) -> None:
    lines = short_log.read_bytes().splitlines(keepends=True)
    bad = tmp_path / "one_bad_byte.log"
    damaged = bytearray(lines[100])
    damaged[25] = 0xE9  # one non-ASCII byte in the data of line 101
    bad.write_bytes(b"".join([*lines[:100], bytes(damaged), *lines[101:]]))
    assert main(["decode", str(bad)]) == 1  # problems found
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "line 101: not ASCII text: byte 0xe9 at column 26" in captured.err, captured.err
    total = len(lines)
    assert f"{total - 1} frames, {total - 1} decoded, 1 corrupt lines" in captured.err
    assert captured.out.count("\n") == total - 1  # every other frame, one line each


def test_decode_refuses_a_binary_file_named_log(capsys, tmp_path) -> None:
    path = tmp_path / "binary.log"
    path.write_bytes(b"\x00\x01LOGG\x00" * 100)
    err = _refused(capsys, ["decode", str(path)])
    assert "binary.log: not a candump log (binary data)" in err


# -- buses that cannot work ----------------------------------------------------------------------
@pytest.mark.parametrize("command", ["run", "selftest"])
def test_the_virtual_bus_is_refused_by_commands_that_start_processes(command, tmp_path) -> None:
    args = [command, "-i", "virtual"] + (["--out", str(tmp_path / "x")] if command == "run" else [])
    done = _hil(*args)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert f"hil {command} starts processes" in done.stderr
    assert "'virtual' bus exists only inside one process" in done.stderr
    assert "hil sim" in done.stderr
    assert not (tmp_path / "x").exists()


def test_run_processes_refuses_the_virtual_bus(tmp_path) -> None:
    with pytest.raises(BusConfigError, match="exists only inside one process"):
        run_processes(
            "launch_flat", [], resolve_bus("virtual"), tmp_path, clock="lockstep", out=None
        )
    assert not (tmp_path / "nodes").exists(), "refused before anything started"


# -- output --------------------------------------------------------------------------------------
def test_a_closed_pipe_ends_quietly(short_log) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "decode", str(short_log)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        proc.stdout.close()  # `| head -1`
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert b"PLANT_Driveline" in first
    assert proc.returncode == 141, err
    assert b"Traceback" not in err and b"BrokenPipeError" not in err, err
    # the one note before the output: which DBC decodes the run folder's log
    late = [line for line in err.splitlines() if b"decoded with the run folder's DBC" not in line]
    assert late == [], "nothing is printed after the reader went away"


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_uses_carriage_returns_only_on_a_terminal() -> None:
    now = [0.0]
    for out, tty in ((io.StringIO(), False), (_Tty(), True)):
        now[0] = 0.0
        line = ProgressLine(out, tty_every_s=0.5, plain_every_s=5.0, clock=lambda: now[0])
        for k in range(1, 41):  # 10 s in steps of 0.25 s (exact in binary)
            now[0] = k * 0.25
            line.update(f"t = {now[0]:.2f}")
        line.done("done")
        text = out.getvalue()
        if tty:
            assert text.count("\r") == 21 and text.endswith("\rdone\n")  # every 0.5 s, the end
            assert "\n" not in text[:-1], "one line, rewritten in place"
        else:
            assert "\r" not in text
            assert text.splitlines() == ["t = 5.00", "t = 10.00", "done"]


def test_hil_sim_progress_into_a_file_has_no_carriage_return(tmp_path) -> None:
    done = _hil("sim", "launch_flat", "--set", "run.duration_s=1", "--out", str(tmp_path / "s"))
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr and "\r" not in done.stdout
    assert "simulated: done" in done.stderr


# -- hil bench without the dev extras --------------------------------------------------------------
@pytest.mark.slow
def test_bench_without_the_dev_extras_names_the_extra_to_install(tmp_path) -> None:
    hide = "import sys; sys.modules['daqp'] = sys.modules['cvxpy'] = None; "
    run = "from hil.cli import main; sys.exit(main(['bench', '--out', sys.argv[1]]))"
    done = subprocess.run(
        [sys.executable, "-c", hide + run, str(tmp_path / "bench.json")],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert "the benchmark needs daqp and cvxpy (not installed here)" in done.stderr
    assert "pip install 'clutch-hil[dev]'" in done.stderr
    assert not (tmp_path / "bench.json").exists()


# -- the attack issue's table: bad inputs are exit 2, naming the key or the file -----------------
def _parser_refused(capsys, argv: list[str]) -> str:
    """A value the parser checks (``--fault``): exit status 2 with the usage, no traceback."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_a_deeply_nested_toml_is_refused(capsys, tmp_path) -> None:
    deep = "x = " + "[" * 20_000 + "]" * 20_000 + "\n"
    scenario = tmp_path / "deep.toml"
    scenario.write_text(deep)
    assert f"{scenario}: invalid TOML: nested too deeply" in _refused(
        capsys, ["sim", str(scenario)]
    )
    matrix = tmp_path / "deep_matrix.toml"
    matrix.write_text('description = "d"\n' + deep)
    err = _refused(capsys, ["campaign", str(matrix), "--out", str(tmp_path / "c")])
    assert f"{matrix}: invalid TOML: nested too deeply" in err


@pytest.mark.parametrize("where", ["set", "file"])
def test_an_integer_of_5000_digits_is_refused(capsys, tmp_path, where) -> None:
    digits = "1" * 5000
    if where == "set":
        argv = ["sim", "--set", f"run.seed={digits}", "--out", str(tmp_path / "o")]
        fragment = "override run.seed: Exceeds the limit (4300 digits)"
    else:
        scenario = tmp_path / "big.toml"
        scenario.write_text(f"[run]\nseed = {digits}\n")
        argv = ["sim", str(scenario), "--out", str(tmp_path / "o")]
        fragment = f"{scenario}: invalid TOML: Exceeds the limit (4300 digits)"
    assert fragment in _refused(capsys, argv)


@pytest.mark.parametrize(
    ("log", "fragment"),
    [
        ("/etc/passwd", "not a CAN log python-can reads"),
        ("../../../../../../../../etc/passwd", "not a CAN log python-can reads"),
        ("text.log", "not a CAN log python-can reads"),
        ("empty.log", "holds no CAN frame"),
        ("missing.log", "no such file"),
        (".", "not a regular file"),
    ],
)
def test_a_replay_log_that_is_not_a_can_log_is_refused_at_load(
    capsys, tmp_path, monkeypatch, log, fragment
) -> None:
    """From the command line and from a matrix (relative to the matrix file), before any run."""
    (tmp_path / "text.log").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (tmp_path / "empty.log").write_text("")
    fault = f"replay:log={log},message=TCU_ClutchCmd"
    matrix = tmp_path / "m.toml"
    matrix.write_text(
        'description = "d"\n[defaults]\nchecks = ["exit_status"]\n'
        f'[[groups]]\nname = "g"\ndescription = "d"\nfaults = ["{fault}"]\n'
    )
    err = _refused(capsys, ["campaign", str(matrix), "--out", str(tmp_path / "c")])
    assert fragment in err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())
    if not log.startswith("."):
        monkeypatch.chdir(tmp_path)  # the command line's log is relative to the working directory
        assert fragment in _parser_refused(
            capsys, ["sim", "--fault", fault, "--out", str(tmp_path / "o")]
        )


def test_a_matrix_replay_log_is_relative_to_the_matrix_file(tmp_path, short_log) -> None:
    from hil.campaign.matrix import load_matrix

    folder = tmp_path / "matrices"
    folder.mkdir()
    (folder / "rec.log").write_bytes(short_log.read_bytes())
    matrix = folder / "m.toml"
    matrix.write_text(
        'description = "d"\n[defaults]\nchecks = ["exit_status"]\n'
        '[[groups]]\nname = "g"\ndescription = "d"\n'
        'faults = ["replay:log=rec.log,message=TCU_ClutchCmd"]\n'
    )
    (fault,) = load_matrix(str(matrix)).groups[0].faults
    assert str(folder / "rec.log") in fault


@pytest.mark.parametrize("kind", ["file", "not_a_folder"])
def test_a_campaign_out_that_is_a_file_or_cannot_be_made_is_refused(capsys, tmp_path, kind) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    out = blocker if kind == "file" else blocker / "sub"
    err = _refused(capsys, ["campaign", "faults", "--out", str(out)])
    assert f"--out {out}: " in err


@pytest.mark.parametrize(
    ("kwarg", "fragment"),
    [
        ("port=99999", "udp_multicast port=99999: a udp port is 1..65534"),
        ("port=0", "a udp port is 1..65534"),
        ("port=65535", "a udp port is 1..65534"),
        ("port=x", "bus option port='x': expected an integer"),
        ("hop_limit=x", "bus option hop_limit='x': expected an integer"),
    ],
)
def test_a_bad_udp_port_is_refused(capsys, tmp_path, kwarg, fragment) -> None:
    argv = ["run", "-i", "udp_multicast", "--bus-kwargs", kwarg, "--out", str(tmp_path / "o")]
    assert fragment in _refused(capsys, argv)


@pytest.mark.parametrize(
    ("fault", "fragment"),
    [
        (
            'spoof:message=TCU_ClutchCmd,signals="ThrowoutPosCmd=99"',
            "TCU_ClutchCmd.ThrowoutPosCmd=99 is outside its DBC range [0, 10]",
        ),
        (
            'spoof:message=TCU_EngineTorqueReq,signals="TorqueRequest=-5000"',
            "TCU_EngineTorqueReq.TorqueRequest=-5000 is outside its DBC range",
        ),
        (
            "stuck_signal:signal=PLANT_Driveline.ClutchSpeed,value=99999",
            "PLANT_Driveline.ClutchSpeed=99999 is outside its DBC range [-50, 600]",
        ),
    ],
)
def test_a_fault_value_outside_its_dbc_range_is_refused_not_clamped(
    capsys, tmp_path, fault, fragment
) -> None:
    assert fragment in _parser_refused(
        capsys, ["sim", "--fault", fault, "--out", str(tmp_path / "o")]
    )


def test_a_nul_byte_costs_its_line_only(capsys, short_log, tmp_path) -> None:
    lines = short_log.read_bytes().splitlines(keepends=True)
    damaged = bytearray(lines[200])
    damaged[22] = 0
    bad = tmp_path / "nul.log"
    bad.write_bytes(b"".join([*lines[:200], bytes(damaged), *lines[201:]]))
    assert main(["decode", str(bad)]) == 1
    captured = capsys.readouterr()
    assert "line 201: a NUL byte at column 23" in captured.err, captured.err[-2000:]
    total = len(lines)
    assert f"{total - 1} frames, {total - 1} decoded, 1 corrupt lines" in captured.err
    assert captured.out.count("\n") == total - 1


def test_the_dashboard_without_bokeh_names_the_extra(capsys, tmp_path, monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "bokeh" else real(name, *a)
    )
    err = _refused(capsys, ["campaign", "faults", "--dashboard", "--out", str(tmp_path / "c")])
    assert "--dashboard needs bokeh: pip install 'clutch-hil[dask]'" in err
    assert not (tmp_path / "c").exists()  # refused before anything
