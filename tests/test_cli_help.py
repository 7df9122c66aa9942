"""The command line without rough edges: a typo gets its command's usage and the closest
option or command, bash completes commands and options (shtab), and every help ends with
examples that parse."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys

import pytest

from hil.cli import COMMANDS, build_parser


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=120
    )


def _main(capsys, *args: str) -> tuple[int, str]:
    from hil.cli import main

    with pytest.raises(SystemExit) as end:  # argparse's error: exit 2
        main(list(args))
    return int(end.value.code), capsys.readouterr().err


def test_a_typo_in_an_option_gets_its_command_s_usage_and_the_closest_option(capsys) -> None:
    code, err = _main(capsys, "run", "--clokc", "lockstep")
    assert code == 2
    assert err.startswith("usage: hil run ")
    assert "unrecognized arguments: --clokc" in err and "did you mean --clock?" in err
    code, err = _main(capsys, "export", "arxml", "--otu", "x.arxml")
    assert code == 2 and err.startswith("usage: hil export arxml ")
    assert "did you mean --out?" in err


def test_a_typo_in_a_command_gets_the_closest_command(capsys) -> None:
    code, err = _main(capsys, "rn", "--clock", "lockstep")
    assert code == 2 and "unknown command 'rn' (did you mean run?" in err


@pytest.fixture(scope="module")
def completion(tmp_path_factory):
    """`hil --print-completion bash`, in a file."""
    script = _hil("--print-completion", "bash")
    assert script.returncode == 0 and "complete" in script.stdout
    path = tmp_path_factory.mktemp("completion") / "hil.bash"
    path.write_text(script.stdout)
    return path


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
@pytest.mark.parametrize(
    ("line", "wanted"),
    [("hil ex", {"export"}), ("hil run --cl", {"--clock"}), ("hil export ", {"arxml", "mf4"})],
)
def test_bash_completes_commands_and_options(completion, line, wanted) -> None:
    words = shlex.split(line) + ([""] if line.endswith(" ") else [])
    drive = (
        f"source {completion}; COMP_WORDS=({' '.join(shlex.quote(w) for w in words)}); "
        f"COMP_CWORD={len(words) - 1}; COMP_LINE={shlex.quote(line)}; COMP_POINT=${{#COMP_LINE}}; "
        f"_shtab_hil hil {shlex.quote(words[-1])} {shlex.quote(words[-2])}; "
        'printf "%s\\n" "${COMPREPLY[@]}"'
    )
    done = subprocess.run(["bash", "-c", drive], capture_output=True, text=True, timeout=60)
    assert wanted <= set(done.stdout.split()), (done.stdout, done.stderr)


@pytest.mark.parametrize("module", COMMANDS, ids=[m.NAME for m in COMMANDS])
def test_every_help_ends_with_examples_that_parse(module, capsys) -> None:
    parser = build_parser({module.NAME})
    lines = [x.strip() for x in module.EXAMPLES.replace("\\\n", " ").splitlines() if x.strip()]
    assert lines, module.NAME
    for line in lines:
        command = line.split(" #")[0].split(" > ")[0]
        words = shlex.split(command)
        assert words[0] == "hil", line
        if words[1] != module.NAME:  # (an example may show the next step: hil sim after scenarios)
            continue
        parser.parse_args(words[1:])  # argparse exits on an example that does not parse
    with pytest.raises(SystemExit) as end:
        parser.parse_args([module.NAME, "--help"])
    assert end.value.code == 0
    assert "\nexamples:\n" in capsys.readouterr().out
