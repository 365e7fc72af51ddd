"""data_prep.inner_folds: the held-out-scene selection layout, on a fake root and on the shared data when present."""
import os
from pathlib import Path

import pytest

from data_prep import inner_folds
from data_prep.inner_folds import FOLDS, HELD_OUT, InnerFoldError, build, main, scene_of

ROOT = Path(__file__).resolve().parents[1]
STEMS = {"eth": ["biwi_eth"], "hotel": ["biwi_hotel"], "univ": ["students001", "students003", "uni_examples"],
         "zara1": ["crowds_zara01"], "zara2": ["crowds_zara02"]}


def _fake_root(tmp_path):
    """The shared leave-one-out layout (names only): train/ and val/ hold every other scene plus zara03."""
    root = tmp_path / "eth_ucy"
    for fold in FOLDS:
        for split in ("train", "val"):
            (root / fold / split).mkdir(parents=True)
            for scene, stems in STEMS.items():
                for stem in stems if scene != fold else []:
                    (root / fold / split / f"{stem}_{split}.txt").write_text(f"{fold} {split} {stem}\n")
            (root / fold / split / f"crowds_zara03_{split}.txt").write_text(f"{fold} {split} crowds_zara03\n")
        (root / fold / "test").mkdir()
        for stem in STEMS[fold]:
            (root / fold / "test" / f"{stem}.txt").write_text("the fold's test scene\n")
    return root


def test_scene_of_file_names():
    assert scene_of("crowds_zara01_train.txt") == "zara1" and scene_of("crowds_zara02_val.txt") == "zara2"
    assert scene_of("students003_val.txt") == "univ" and scene_of("biwi_eth.txt") == "eth"
    assert scene_of("crowds_zara03_train.txt") == "zara3" and scene_of("biwi_ethx_train.txt") is None


def test_every_scene_held_out_once_and_never_the_folds_own():
    assert sorted(HELD_OUT.values()) == sorted(FOLDS)
    assert all(fold != held for fold, held in HELD_OUT.items())


def test_layout_on_a_fake_root(tmp_path):
    root = _fake_root(tmp_path)
    out = build(root, tmp_path / "inner")
    for fold in FOLDS:
        held = HELD_OUT[fold]
        test = sorted(p.name for p in (out / fold / "test").iterdir())
        assert test == sorted(f"{s}_{split}.txt" for s in STEMS[held] for split in ("train", "val"))
        for split in ("train", "val"):
            names = sorted(p.name for p in (out / fold / split).iterdir())
            # everything of the fold's split but the held-out scene; the fold's own test scene never appears
            expect = sorted(p.name for p in (root / fold / split).iterdir() if scene_of(p.name) != held)
            assert names == expect and "crowds_zara03_" + split + ".txt" in names
            assert all(scene_of(n) not in (held, fold) for n in names)
        for p in (out / fold).glob("*/*.txt"):
            assert p.is_symlink() and Path(os.readlink(p)).parent.parent == (root / fold).resolve()
            assert p.read_text().startswith(fold)  # the fold's own files, never another fold's
    assert sorted(os.listdir(tmp_path)) == ["eth_ucy", "inner"]  # no temporary folder left


def test_bad_roots_are_refused_and_nothing_is_written(tmp_path, capsys):
    root = _fake_root(tmp_path)
    (tmp_path / "taken").mkdir()
    with pytest.raises(InnerFoldError, match="taken: exists"):
        build(root, tmp_path / "taken")
    for p in (root / "zara1" / "val").iterdir():
        p.unlink()
    with pytest.raises(InnerFoldError, match=r"zara1/val: no \.txt files"):
        build(root, tmp_path / "a")
    (root / "zara1" / "val" / "notes.txt").write_text("x")
    assert main(["--data", str(root), "--out", str(tmp_path / "b")]) == 2
    assert "notes.txt: file name matches no ETH/UCY scene" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert sorted(os.listdir(tmp_path)) == ["eth_ucy", "taken"]


def test_shared_data_layout(tmp_path):
    env = os.environ.get("CTXJAX_SHARED_DATA")
    root = (Path(env) if env else ROOT.parent / "shared" / "data") / "eth_ucy"
    if not all((root / f / "train").is_dir() for f in FOLDS):
        pytest.skip(f"shared ETH/UCY data not found at {root}")
    out = build(root, tmp_path / "inner")
    for fold in FOLDS:
        test = [p.name for p in (out / fold / "test").iterdir()]
        assert test and {scene_of(n) for n in test} == {inner_folds.HELD_OUT[fold]}
        own_test = {p.name for p in (root / fold / "test").iterdir()}
        assert not own_test & {p.name for p in (out / fold).glob("*/*")}
