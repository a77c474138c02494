"""The quadsitl command: its dispatch and the in-process score command."""
import re
import subprocess
import sys

from conftest import REPO


def quadsitl(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "quadsitl", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def test_usage_and_unknown_command():
    assert "commands:" in quadsitl().stdout
    bad = quadsitl("frobnicate")
    assert bad.returncode == 2 and "unknown command 'frobnicate'" in bad.stderr


def test_score_flies_the_hover_and_prints_the_filters_error():
    out = quadsitl("score", "hover", "--seed", "1")
    assert out.returncode == 0, out.stderr
    score = float(re.search(r"seed score ([\d.]+) m", out.stdout).group(1))
    # the Hover mission: 5 s on the ground, take-off, 200 s of the scenario, landing
    flown = float(re.search(r"COMPLETED after ([\d.]+) s", out.stdout).group(1))
    assert 230.0 < flown < 240.0
    assert 0.05 < score < 0.35  # the ins target on Hover
    # the same flight on truth: the filter's score beside it, and a warning that it is no vehicle's
    truth = quadsitl("score", "hover", "--seed", "1", "--feedback", "truth")
    assert truth.returncode == 0 and "TRUTH" in truth.stderr
    assert 0.05 < float(re.search(r"seed score ([\d.]+) m", truth.stdout).group(1)) < 0.35
