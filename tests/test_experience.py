"""Experience tuples: in-memory checks, the kit format, and the 2016 layout (Chapter 8)."""

import json
import shutil
import zipfile

import numpy as np
import pytest

from thesis_lib.data.episodes import Episode, ExperienceFormatError, ExperienceSet
from thesis_lib.data.kit_format import load_experience, write_experience
from thesis_lib.data.layout_2016 import (
    decode_pixels,
    detect_pixel_scaling,
    encode_pixels,
    load_2016_layout,
    write_2016_layout,
)


def make_episode(n: int = 6, seed: int = 0, with_extras: bool = True) -> Episode:
    rng = np.random.default_rng(seed)
    q_taken = rng.normal(size=n).astype(np.float32)  # Q of the action taken, every step
    q = q_taken.copy()
    q[::2] = np.nan  # random actions: no greedy Q
    return Episode(
        frames=rng.integers(0, 256, (n + 1, 64, 64), dtype=np.uint8),
        actions=rng.integers(0, 4, n),
        rewards=rng.normal(size=n).astype(np.float32),
        epsilon=np.full(n, 0.5, dtype=np.float32) if with_extras else None,
        q_predicted=q if with_extras else None,
        q_taken=q_taken if with_extras else None,
    )


def make_set() -> ExperienceSet:
    return ExperienceSet([make_episode(6, 0), make_episode(4, 1)])


# -- in memory -----------------------------------------------------------------


def test_transitions_store_each_frame_once_and_map_s_to_s_prime():
    data = make_set()
    t = data.transitions()
    assert len(t) == 10 and len(t.frames) == 12  # 7 + 5 frames, not 20
    s, a, r, sp = data.to_arrays()
    np.testing.assert_array_equal(t.frames[t.state_index], s)
    np.testing.assert_array_equal(t.actions, a)
    np.testing.assert_array_equal(t.rewards, r)
    np.testing.assert_array_equal(t.frames[t.next_index], sp)
    np.testing.assert_array_equal(s[1:6], sp[:5])  # continuity inside episode 0
    assert not np.array_equal(sp[5], s[6])  # the episode boundary is not a transition


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"actions": np.zeros(5, dtype=int)}, r"actions has shape \(5,\), expected \(6,\)"),
        ({"frames": np.zeros((7, 32, 32), np.uint8)}, r"shape \(N \+ 1, 64, 64\)"),
        ({"frames": np.zeros((7, 64, 64), np.float32)}, "must be uint8"),
        ({"rewards": np.array([0, 0, np.nan, 0, 0, 0])}, r"rewards\[2\] is .*nan"),
        ({"actions": np.array([0, 1, 2, 3, 4, 0])}, r"actions\[4\] = 4 is not an action id"),
        ({"q_predicted": np.array([np.nan, 0, 0, np.inf, 0, 0])}, r"q_predicted\[3\] is .*inf"),
        ({"epsilon": np.full(6, 1.5)}, r"epsilon\[0\] = 1.5 is not a probability"),
        ({"q_taken": np.array([0, 0, 0, 0, np.inf, 0])}, r"q_taken\[4\] is .*inf"),
        ({"q_taken": np.zeros(5)}, r"q_taken has shape \(5,\), expected \(6,\)"),
        ({"q_taken": np.zeros(6)}, r"q_taken\[1\] = 0\.0 but q_predicted\[1\] = .*greedy step"),
    ],
)
def test_episode_validation_names_the_array_and_index(change, message):
    good = make_episode()
    names = ("frames", "actions", "rewards", "epsilon", "q_predicted", "q_taken")
    fields = {k: getattr(good, k) for k in names}
    with pytest.raises(ExperienceFormatError, match=message):
        Episode(**{**fields, **change}, source="episode_x.npz")


def test_append_is_all_or_nothing():
    data = ExperienceSet([make_episode()])
    bad = make_episode(seed=1)
    bad.actions[2] = 9  # corrupt after construction
    with pytest.raises(ExperienceFormatError, match="actions"):
        data.append([make_episode(seed=2), bad])
    assert data.n_episodes == 1 and len(data) == 6


# -- kit format ----------------------------------------------------------------


def test_kit_format_round_trip_with_manifest(tmp_path):
    data = make_set()
    manifest = write_experience(data, tmp_path / "exp", generator="test", seed=3)
    meta = json.loads(manifest.read_text())
    assert meta["counts"] == {"episodes": 2, "steps": 10, "frames": 12}
    assert meta["seed"] == 3 and len(meta["episodes"][0]["sha256"]) == 64
    loaded = load_experience(tmp_path / "exp")
    assert loaded.equals(data) and loaded.pixel_scaling == "uint8"
    with pytest.raises(FileExistsError):
        write_experience(data, tmp_path / "exp", generator="test")


def test_q_taken_is_optional_and_files_written_before_it_existed_still_load(tmp_path):
    data = make_set()
    assert data.episodes[0].q_taken is not None  # a random step's Q is kept too
    assert not np.isnan(data.episodes[0].q_taken[0]) and np.isnan(data.episodes[0].q_predicted[0])
    old = ExperienceSet([make_episode(6, 0)])
    old.episodes[0].q_taken = None
    manifest = write_experience(old, tmp_path / "old", generator="test")
    meta = json.loads(manifest.read_text())
    assert meta["episodes"][0]["has_q_taken"] is False
    for entry in meta["episodes"]:  # as a manifest from before q_taken existed
        del entry["has_q_taken"]
    manifest.write_text(json.dumps(meta))
    loaded = load_experience(tmp_path / "old")
    assert loaded.episodes[0].q_taken is None and loaded.equals(old)
    assert not loaded.equals(ExperienceSet([make_episode(6, 0)]))  # q_taken counts in equals


def test_kit_loader_detects_a_changed_file(tmp_path):
    write_experience(make_set(), tmp_path / "exp", generator="test")
    target = tmp_path / "exp" / "episode_001.npz"
    other = tmp_path / "other.npz"
    np.savez(other, frames=np.zeros((3, 64, 64), np.uint8), actions=[0, 1], rewards=[0.0, 1.0])
    shutil.copy(other, target)
    with pytest.raises(ExperienceFormatError, match=r"episode_001\.npz: sha256 does not match"):
        load_experience(tmp_path / "exp")


def test_kit_loader_without_manifest_says_what_to_do(tmp_path):
    with pytest.raises(ExperienceFormatError, match="manifest.json is missing"):
        load_experience(tmp_path)


# -- pixel scalings ------------------------------------------------------------


def test_wrapped_scaling_is_the_2016_uint8_wraparound_and_inverts_exactly():
    x = np.arange(256, dtype=np.uint8).reshape(1, 16, 16)
    wrapped = encode_pixels(x, "wrapped")
    assert wrapped.min() == 0.0 and wrapped.max() == pytest.approx(255 / 128)
    assert wrapped[0, 8, 0] == 0.0 and wrapped[0, 7, 15] == pytest.approx(255 / 128)  # jump at 128
    np.testing.assert_array_equal(wrapped, ((x.astype(int) - 128) % 256) / 128)
    name, back = detect_pixel_scaling(wrapped)
    assert name == "wrapped"
    np.testing.assert_array_equal(back, x)


@pytest.mark.parametrize("scaling", ["centered", "raw", "unit"])
def test_other_scalings_are_detected_and_inverted(scaling):
    x = np.arange(256, dtype=np.uint8).reshape(1, 16, 16)
    name, back = detect_pixel_scaling(encode_pixels(x, scaling))
    assert name == scaling
    np.testing.assert_array_equal(back, x)


def test_values_in_no_scaling_are_refused():
    with pytest.raises(ExperienceFormatError, match="unknown pixel scaling"):
        detect_pixel_scaling(np.full((1, 4, 4), 0.3, np.float32), "D_s.npy")
    assert decode_pixels(np.array([0.3], np.float32), "centered") is None


# -- the 2016 layout -----------------------------------------------------------


@pytest.mark.parametrize("scaling", ["wrapped", "centered"])
@pytest.mark.parametrize("suffix", ["", ".zip"])
def test_round_trip_through_the_2016_layout_keeps_the_data(tmp_path, scaling, suffix):
    data = make_set()
    data.extras["episode_r_history"] = np.array([-0.4, -0.2])
    path = write_2016_layout(data, tmp_path / f"experience_tuples{suffix}", pixel_scaling=scaling)
    if scaling == "wrapped":
        with pytest.warns(UserWarning, match="wrapped"):
            loaded = load_2016_layout(path)
    else:
        loaded = load_2016_layout(path)
    assert loaded.pixel_scaling == scaling
    assert loaded.equals(data)
    write_experience(loaded, tmp_path / "kit", generator="round trip")
    assert load_experience(tmp_path / "kit").equals(data)


def write_plain_2016(folder, data, scaling="wrapped", **overrides):
    """The files exactly as the 2016 code saved them (no kit extras)."""
    folder.mkdir(parents=True, exist_ok=True)
    s, a, r, sp = data.to_arrays()
    arrays = {
        "D_s": encode_pixels(s, scaling)[:, None],
        "D_a": a.astype(np.int32),
        "D_r": r.astype(np.float32),
        "D_s_prime": encode_pixels(sp, scaling)[:, None],
        "q_predicted": np.concatenate([e.q_predicted for e in data.episodes]),
    }
    arrays.update(overrides)
    for name, value in arrays.items():
        if value is not None:
            np.save(folder / f"{name}.npy", value)
    return folder


def test_plain_2016_files_in_a_zip_with_a_top_level_folder(tmp_path):
    data = make_set()
    folder = write_plain_2016(tmp_path / "experience_tuples", data, "centered")
    archive = tmp_path / "experience_tuples.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for f in folder.iterdir():
            z.write(f, f"experience_tuples/{f.name}")
    loaded = load_2016_layout(archive)
    assert loaded.n_episodes == 2  # boundaries found from s'/s continuity
    assert [e.n_steps for e in loaded] == [6, 4]
    assert all(e.epsilon is None for e in loaded)
    for mine, theirs in zip(loaded, data, strict=True):
        np.testing.assert_array_equal(mine.frames, theirs.frames)
        np.testing.assert_array_equal(mine.q_predicted, theirs.q_predicted)
        assert mine.q_taken is None  # the 2016 code saved no Q of random steps


def test_episode_length_and_continuity_errors(tmp_path):
    data = make_set()
    folder = write_plain_2016(tmp_path / "d", data)
    with pytest.raises(ExperienceFormatError, match="not a whole number of episodes of 4"):
        load_2016_layout(folder, episode_length=4)
    with pytest.raises(ExperienceFormatError, match=r"D_s_prime\[5\] differs from D_s\[6\]"):
        load_2016_layout(folder, episode_length=10)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"D_r": np.zeros(9, np.float32)}, r"D_r\.npy: shape \(9,\), expected \(10,\)"),
        ({"D_s": np.zeros((10, 64, 64), np.float32)}, r"D_s\.npy: shape \(10, 64, 64\), expected"),
        ({"D_r": np.array([0, 1, np.inf, 0, 0, 0, 0, 0, 0, 0], np.float32)}, r"D_r\.npy: D_r\[2\]"),
        (
            {"D_a": np.array([0, 1, 2, 3, 0, 1, -1, 0, 0, 0], np.int32)},
            r"D_a\.npy: D_a\[6\] = -1 is not an action id",
        ),
        (
            {"D_s_prime": np.full((10, 1, 64, 64), 0.3, np.float32)},
            r"D_s_prime\.npy: unknown pixel",
        ),
        ({"D_s": np.full((10, 1, 64, 64), np.nan, np.float32)}, r"D_s\.npy: D_s\[0, 0, 0, 0\]"),
        ({"D_r": None}, r"missing D_r\.npy"),
        ({"q_predicted": np.zeros(3, np.float32)}, r"q_predicted\.npy: shape \(3,\)"),
    ],
)
def test_2016_loader_errors_name_the_file(tmp_path, override, message):
    folder = write_plain_2016(tmp_path / "d", make_set(), **override)
    with pytest.raises(ExperienceFormatError, match=message):
        load_2016_layout(folder)


def test_failed_load_leaves_the_buffer_untouched(tmp_path):
    data = make_set()
    folder = write_plain_2016(tmp_path / "d", data, D_a=np.full(10, 7, np.int32))
    with pytest.raises(ExperienceFormatError):
        data.append(load_2016_layout(folder))
    assert data.n_episodes == 2 and len(data) == 10


def test_bright_wrapped_data_is_reported_as_centered_since_the_wrap_did_not_change_it(tmp_path):
    data = ExperienceSet([make_episode()])
    data.episodes[0].frames[:] = np.maximum(data.episodes[0].frames, 128)
    path = write_2016_layout(data, tmp_path / "d", pixel_scaling="wrapped")
    loaded = load_2016_layout(path)
    assert loaded.pixel_scaling == "centered"
    assert loaded.equals(data)


def replace_episode_file(directory, index, **arrays):
    """Rewrite one episode file and its manifest sha256, as another tool might."""
    import hashlib

    name = f"episode_{index:03d}.npz"
    np.savez(directory / name, **arrays)
    manifest = json.loads((directory / "manifest.json").read_text())
    digest = hashlib.sha256((directory / name).read_bytes()).hexdigest()
    manifest["episodes"][index]["sha256"] = digest
    (directory / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ({"frames": np.zeros((5, 64, 64), np.uint8), "actions": [0] * 4}, "'rewards' is missing"),
        (
            {
                "frames": np.zeros((5, 64, 64), np.uint8),
                "actions": [0] * 4,
                "rewards": [0, np.nan, 0, 0],
            },
            r"episode_001\.npz: rewards\[1\]",
        ),
        (
            {"frames": np.zeros((4, 64, 64), np.uint8), "actions": [0] * 3, "rewards": [0.0] * 3},
            r"episode_001\.npz: holds 3 steps but the manifest says 4",
        ),
    ],
)
def test_kit_loader_names_the_bad_file(tmp_path, arrays, message):
    write_experience(make_set(), tmp_path / "exp", generator="test")
    replace_episode_file(tmp_path / "exp", 1, **arrays)
    with pytest.raises(ExperienceFormatError, match=message):
        load_experience(tmp_path / "exp")


def test_kit_loader_reports_a_missing_episode_file(tmp_path):
    write_experience(make_set(), tmp_path / "exp", generator="test")
    (tmp_path / "exp" / "episode_000.npz").unlink()
    with pytest.raises(ExperienceFormatError, match=r"episode_000\.npz: listed in .* but missing"):
        load_experience(tmp_path / "exp")


@pytest.mark.parametrize("suffix", ["", ".zip"])
def test_a_failed_write_leaves_no_temporary_and_keeps_the_old_data(tmp_path, suffix):
    target = tmp_path / f"tuples{suffix}"
    write_2016_layout(make_set(), target)
    before = sorted(p.name for p in tmp_path.iterdir())
    unsavable = make_set()
    # An object array cannot be saved without pickle: the write fails after the
    # D_s/D_a/D_r/D_s_prime files are already in the temporary folder or zip.
    unsavable.extras["episode_r_history"] = np.array([{"not": "numbers"}], dtype=object)
    with pytest.raises(ValueError, match="allow_pickle"):
        write_2016_layout(unsavable, target, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert load_2016_layout(target).equals(load_2016_layout(target))
    assert len(load_2016_layout(target)) == len(make_set())


def test_a_failed_kit_write_leaves_no_temporary(tmp_path):
    unsavable = make_set()
    unsavable.extras["episode_r_history"] = np.array([{"not": "numbers"}], dtype=object)
    with pytest.raises(ValueError, match="allow_pickle"):
        write_experience(unsavable, tmp_path / "kit", generator="test")
    assert list(tmp_path.iterdir()) == []
