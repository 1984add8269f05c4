"""The command line: collect writes a dataset and prints its summary; bad usage is one line and exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from envs.datasets import summarize
from pipelines.cli import main


def test_collect_writes_and_summarises(tmp_path, capsys):
    out = tmp_path / "d" / "s.h5"
    assert (
        main(
            [
                "collect",
                "--env",
                "daft/PushSwitch-Single-v2",
                "--episodes",
                "3",
                "--policy",
                "scripted",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "dataset written" in text and "success rate" in text and "single" in text
    assert summarize(out).episodes == 3


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "daft/Nope-v0", "--episodes", "2"], "unknown env id 'daft/Nope-v0'"),
        (["--env", "daft/PushSwitch-v2", "--episodes", "0"], "argument --episodes"),
        (["--env", "daft/PushSwitch-v2", "--episodes", "2", "--boxes", "40"], "do not fit on the table"),
        (["--env", "daft/PushSwitch-v2", "--episodes", "2", "--policy", "greedy"], "argument --policy"),
        (["--env", "daft/PushSwitch-v2", "--episodes", "2", "--boxes", "-1"], "argument --boxes"),
    ],
)
def test_bad_usage_is_one_clear_line_and_exit_2(tmp_path, args, message):
    cmd = [sys.executable, "-m", "pipelines.cli", "collect", *args, "--out", str(tmp_path / "x.h5")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "x.h5").exists()


def test_existing_output_is_refused(tmp_path):
    out = tmp_path / "x.h5"
    out.write_bytes(b"precious")
    cmd = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "collect",
        "--env",
        "daft/PushSwitch-2P-v2",
        "--episodes",
        "1",
        "--out",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--overwrite" in res.stderr
    assert out.read_bytes() == b"precious"
