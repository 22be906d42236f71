"""session.yaml parsing: every mistake is one line naming the file, line, key and a fix."""

from __future__ import annotations

from pathlib import Path

import pytest

from workflow.core.errors import ConfigError, InputError
from workflow.io.session import load_session


def _session(tmp_path: Path, text: str, files=()) -> Path:
    for f in files:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_bytes(b"")
    (tmp_path / "session.yaml").write_text(text)
    return tmp_path


GOOD = 'board: {inner_corners: [9, 6], square_mm: 24.23}\nleft: "left*.jpg"\nright: "right*.jpg"\n'


def test_valid_session_pairs_in_sorted_order(tmp_path):
    d = _session(tmp_path, GOOD, [f"{s}{i:02d}.jpg" for s in ("left", "right") for i in (3, 1, 2)])
    s = load_session(d)
    assert s.board.inner_corners == (9, 6) and s.board.square_mm == pytest.approx(24.23)
    assert [(a.name, b.name) for a, b in s.pairs()] == [
        ("left01.jpg", "right01.jpg"), ("left02.jpg", "right02.jpg"), ("left03.jpg", "right03.jpg")]
    assert s.options.max_rms_px == 1.0  # defaults apply without an options: block


def test_unknown_key_has_line_and_did_you_mean(tmp_path):
    d = _session(tmp_path, GOOD + "optoins: {min_views: 4}\n")
    with pytest.raises(ConfigError) as e:
        load_session(d)
    msg = str(e.value)
    assert msg.startswith(f"{d / 'session.yaml'}:4: optoins: unknown key")
    assert "did you mean 'options'?" in msg and "\n" not in msg


def test_unknown_board_key_and_option(tmp_path):
    d = _session(tmp_path, GOOD.replace("square_mm", "square_size"))
    with pytest.raises(ConfigError, match=r"session.yaml:1: board.square_size: unknown parameter.*"
                                          r"did you mean 'square_mm'"):
        load_session(d)
    d = _session(tmp_path, GOOD + "options:\n  min_view: 4\n")
    with pytest.raises(ConfigError, match=r":5: options.min_view: .*did you mean 'min_views'"):
        load_session(d)


def test_square_in_metres_is_caught(tmp_path):
    d = _session(tmp_path, GOOD.replace("24.23", "0.025"))
    with pytest.raises(ConfigError, match=r"board.square_mm: .*implausibly small.*0.025 m = 25 mm"):
        load_session(d)


def test_bad_types(tmp_path):
    d = _session(tmp_path, GOOD.replace("[9, 6]", "[9.5, 6]"))
    with pytest.raises(ConfigError, match=r"board.inner_corners: must be an integer \(got 9.5\)"):
        load_session(d)
    d = _session(tmp_path, GOOD.replace("[9, 6]", "[9, 6, 4]"))
    with pytest.raises(ConfigError, match=r"must have 2 elements"):
        load_session(d)
    d = _session(tmp_path, "board: {inner_corners: [9, 6]}\nleft: a*.png\nright: b*.png\n")
    with pytest.raises(ConfigError, match=r"board.square_mm: missing"):
        load_session(d)
    d = _session(tmp_path, 'board: {inner_corners: [9, 6], square_mm: 25}\nright: "r*.png"\n')
    with pytest.raises(ConfigError, match=r"left: missing key 'left'"):
        load_session(d)


def test_missing_right_image_names_the_file(tmp_path):
    files = [f"left{i:02d}.jpg" for i in range(1, 5)] + [f"right{i:02d}.jpg" for i in (1, 2, 4)]
    s = load_session(_session(tmp_path, GOOD, files))
    with pytest.raises(InputError) as e:
        s.pairs()
    msg = str(e.value)
    assert "4 left images but 3 right images (left03.jpg has no right image)" in msg
    assert msg.startswith(str(tmp_path / "session.yaml") + ":3: right:") and "\n" not in msg


def test_glob_matching_nothing(tmp_path):
    s = load_session(_session(tmp_path, GOOD, ["right01.jpg"]))
    with pytest.raises(InputError, match=r":2: left: no image matches \(got 'left\*.jpg'"):
        s.pairs()


def test_not_a_session(tmp_path):
    with pytest.raises(ConfigError, match="calibration session not found"):
        load_session(tmp_path)
    d = _session(tmp_path, GOOD + "synthetic: rig.yaml\n")
    with pytest.raises(ConfigError, match=r":4: synthetic: rig file not found"):
        load_session(d)


@pytest.mark.data
def test_repository_session_reads_the_shared_images(repo, shared_data):
    if shared_data.resolve() != (repo.parent / "shared" / "data").resolve():
        pytest.skip("calib/opencv-stereo globs ../shared/data beside the repository")
    pairs = load_session(repo / "calib" / "opencv-stereo").pairs()
    assert len(pairs) == 13  # the OpenCV sample set: pairs 01-09, 11-14
    assert all(a.name[4:] == b.name[5:] for a, b in pairs)
