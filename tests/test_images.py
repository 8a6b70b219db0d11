"""The Section 7.2 training-image loader: the right set loads, and every way a set can be
wrong (missing, wrong size, colour, wrong count) is an error naming the file."""

import zipfile

import numpy as np
import pytest
from PIL import Image

from thesis_lib.data.images import synthetic_road_images, track_labels, training_images


def write_set(folder, n=40, size=(64, 64), mode="L"):
    folder.mkdir(parents=True, exist_ok=True)
    images = synthetic_road_images(n, seed=2)
    names = [f"track_{'ab'[k // 20 % 2]}_{k % 20:02d}.png" for k in range(n)]
    for name, image in zip(names, images):
        picture = Image.fromarray(image, "L")
        if size != (64, 64):
            picture = picture.resize((size[1], size[0]))
        picture.convert(mode).save(folder / name)
    return images, names


def test_loads_forty_images_in_name_order(tmp_path):
    images, names = write_set(tmp_path / "set")
    loaded, loaded_names = training_images(tmp_path / "set", return_names=True)
    assert loaded.shape == (40, 64, 64) and loaded.dtype == np.uint8
    assert loaded_names == sorted(names)
    np.testing.assert_array_equal(loaded, images[np.argsort(names)])
    assert track_labels(loaded_names).tolist() == [0] * 20 + [1] * 20


def test_missing_folder_says_where_the_images_come_from(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist.*race simulator"):
        training_images(tmp_path / "nowhere")


def test_wrong_count_is_an_error_unless_asked(tmp_path):
    write_set(tmp_path / "few", n=7)
    with pytest.raises(ValueError, match="holds 7 PNG images, expected 40"):
        training_images(tmp_path / "few")
    assert training_images(tmp_path / "few", expected_count=None).shape == (7, 64, 64)


def test_wrong_size_names_the_file_and_resizes_only_when_asked(tmp_path):
    write_set(tmp_path / "big", n=3, size=(96, 128))
    with pytest.raises(ValueError, match=r"track_a_00\.png is 128x96.*resize=\(64, 64\)"):
        training_images(tmp_path / "big", expected_count=3)
    resized = training_images(tmp_path / "big", resize=(64, 64), expected_count=3)
    assert resized.shape == (3, 64, 64)


def test_colour_images_need_grayscale_true(tmp_path):
    write_set(tmp_path / "rgb", n=2, mode="RGB")
    with pytest.raises(ValueError, match=r"track_a_00\.png has colour mode 'RGB'.*grayscale=True"):
        training_images(tmp_path / "rgb", expected_count=2)
    gray = training_images(tmp_path / "rgb", grayscale=True, expected_count=2)
    write_set(tmp_path / "gray", n=2)
    reference = training_images(tmp_path / "gray", expected_count=2)
    assert np.abs(gray.astype(int) - reference.astype(int)).max() <= 1


def test_loads_a_zip_like_the_released_training_images(tmp_path):
    _, names = write_set(tmp_path / "set")
    archive = tmp_path / "training_images.zip"
    with zipfile.ZipFile(archive, "w") as handle:
        for name in names:
            handle.write(tmp_path / "set" / name, f"training_images/{name}")
        handle.writestr("__MACOSX/training_images/._track_a_00.png", b"junk")
        handle.writestr("training_images/readme.txt", "not an image")
    loaded = training_images(archive)
    np.testing.assert_array_equal(loaded, training_images(tmp_path / "set"))


def test_unreadable_png_names_the_file(tmp_path):
    folder = tmp_path / "broken"
    write_set(folder, n=2)
    (folder / "track_b_99.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"track_b_99\.png is not a readable image"):
        training_images(folder, expected_count=3)


def test_stand_ins_replace_only_the_missing_default_set(tmp_path, monkeypatch, capsys):
    from thesis_lib.data import images as module
    from thesis_lib.data.images import training_images_or_stand_ins

    images, names = write_set(tmp_path / "set")
    loaded, loaded_names, source = training_images_or_stand_ins(tmp_path / "set")
    assert source == str(tmp_path / "set") and loaded_names == sorted(names)
    np.testing.assert_array_equal(loaded, images[np.argsort(names)])
    monkeypatch.setattr(module, "TRAINING_IMAGES_DIR", tmp_path / "nowhere")
    stand_ins, stand_in_names, source = training_images_or_stand_ins(seed=4)
    np.testing.assert_array_equal(stand_ins, synthetic_road_images(40, seed=4))
    assert stand_in_names[0] == "track_a_00.png" and stand_in_names[-1] == "track_b_19.png"
    assert track_labels(stand_in_names).tolist() == [0] * 20 + [1] * 20
    assert source.startswith("synthetic") and "NOTE:" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="does not exist"):
        training_images_or_stand_ins(tmp_path / "also_nowhere")
