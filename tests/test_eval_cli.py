"""`workflow eval` with several methods in one run: per-method tables and the comparison."""

from __future__ import annotations

from workflow.cli import main


def test_several_methods_in_one_run_with_ratios_to_sgbm(shared_data, capsys):
    rc = main(["eval", str(shared_data / "middlebury_2003"), "--method",
               "window,opencv-sgbm"])
    out = capsys.readouterr().out
    assert rc == 0
    assert out.count("method window:") == 1 and out.count("method opencv-sgbm:") == 1
    comp = {line.split()[0]: line.split() for line in out.splitlines()[-2:]}
    assert comp["opencv-sgbm"][7] == "1.000"  # SGBM against itself
    nbad2_window, ratio = float(comp["window"][1]), float(comp["window"][7])
    nbad2_sgbm = float(comp["opencv-sgbm"][1])
    assert abs(ratio - nbad2_window / nbad2_sgbm) < 2e-3  # the ratio is of the printed means
    flat = float(comp["window"][3])
    assert 0.0 <= flat <= 100.0  # Teddy has untextured pixels (11 % per the data README)


def test_unknown_method_fails_before_any_work(shared_data, capsys):
    rc = main(["eval", str(shared_data / "middlebury_2003"), "--method", "window,nope"])
    assert rc == 2 and "nope" in capsys.readouterr().err
