"""Work dirs (ctxjax/checkpoints.py): a corrupt latest checkpoint falls back to the one before with one warning
naming both; none usable is one line naming every step; metrics.jsonl cut in its last line; the lock; a finished
run re-run with more (or fewer) epochs. Trainings are tiny (64 windows, 4 steps an epoch, 2 epochs)."""
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from ctxjax import checkpoints, parallel
from ctxjax.checkpoints import CheckpointError, WorkDirInUseError, WorkDirLock, read_metrics
from ctxjax.train import train

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(smoke_cfg, smoke_splits):
    """(cfg, train arrays, val arrays): 8 steps in all; checkpoints at 3, 4 (epoch), 6 and 8, the last two kept."""
    cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, epochs=2, checkpoint_every=3))
    tr = {k: v[:64] for k, v in smoke_splits["train"][0].items()}
    va = {k: v[:32] for k, v in smoke_splits["val"][0].items()}
    return cfg, tr, va


@pytest.fixture(scope="module")
def finished(tmp_path_factory, tiny):
    """(work dir of a finished tiny run, its final state); tests work on copies (_copy)."""
    cfg, tr, va = tiny
    work = tmp_path_factory.mktemp("finished") / "w"
    state = train(cfg, tr, va, work, progress=False, log=lambda m: None)
    assert sorted(int(p.name) for p in (work / "ckpt").iterdir()) == [6, 8]
    return work, state


def _copy(finished, tmp_path) -> Path:
    work = tmp_path / "w"
    shutil.copytree(finished[0], work)
    return work


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _flip_a_byte(step_dir: Path) -> None:
    """One bit of every array file of the step (tensorstore's checksums: DATA_LOSS)."""
    for p in (step_dir / "default" / "d").iterdir():
        b = bytearray(p.read_bytes())
        b[len(b) // 2] ^= 1
        p.write_bytes(bytes(b))


def _abstract(state):
    return parallel.abstract_replicated(state, parallel.make_mesh())


def test_corrupt_latest_falls_back_to_the_previous_and_trains_to_the_same_state(tmp_path, tiny, finished):
    cfg, tr, va = tiny
    work = _copy(finished, tmp_path)
    _flip_a_byte(work / "ckpt" / "8")
    with (work / "metrics.jsonl").open("a") as f:  # and a record cut short, as a kill while appending leaves it
        f.write('{"step": 12, "epoch": 3, "val_a')
    logs = []
    state = train(cfg, tr, va, work, progress=False, log=logs.append)
    warning = next(m for m in logs if m.startswith("warning: checkpoint"))
    assert "\n" not in warning
    assert f"{work / 'ckpt' / '8'} unreadable" in warning and "DATA_LOSS" in warning and "checksum" in warning
    assert f"using {work / 'ckpt' / '6'} instead (step 6)" in warning and "tensorstore_spec" not in warning
    assert any("metrics.jsonl: line 3 is cut short" in m for m in logs)
    assert any("resuming from step 6 (epoch 1 + 2 steps), training to 2 epochs (step 8)" in m for m in logs)
    for a, b in zip(_leaves(finished[1]), _leaves(state)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    assert (work / "ckpt-unreadable" / "8" / "default").is_dir()  # set aside, not deleted
    assert sorted(int(p.name) for p in (work / "ckpt").iterdir()) == [6, 8]
    assert [r["step"] for r in read_metrics(work / "metrics.jsonl")] == [4, 8]
    assert (work / "metrics.jsonl").read_text().endswith("}\n")


def _garbage_checkpoint_metadata(d):
    (d / "_CHECKPOINT_METADATA").write_text("{not json")


def _truncated_metadata(d):
    p = d / "default" / "_METADATA"
    p.write_bytes(p.read_bytes()[:100])


def _no_metadata(d):
    (d / "default" / "_METADATA").unlink()


def _truncated_manifest(d):
    p = d / "default" / "manifest.ocdbt"
    p.write_bytes(p.read_bytes()[:40])


def _empty_step(d):
    shutil.rmtree(d)
    d.mkdir()


@pytest.mark.parametrize("corrupt, why", [
    (_garbage_checkpoint_metadata, r"8/_CHECKPOINT_METADATA: not valid JSON \(Expecting property name"),
    (_truncated_metadata, r"8/default/_METADATA: not valid JSON \((Expecting|Unterminated) .*\(char \d+\)\)"),
    (_no_metadata, r"8/default/_METADATA: missing"),
    (_truncated_manifest, r"8/default/manifest.ocdbt: Error decoding manifest: .* \(DATA_LOSS\)"),
    (_empty_step, r"8/_CHECKPOINT_METADATA: missing"),
], ids=["garbage-json", "truncated-metadata", "no-metadata", "truncated-manifest", "empty-step-dir"])
def test_each_corruption_is_one_warning_naming_both_checkpoints(tmp_path, finished, corrupt, why, capfd):
    work = _copy(finished, tmp_path)
    corrupt(work / "ckpt" / "8")
    logs = []
    ck = checkpoints.Checkpoints(work, log=logs.append)
    try:
        state = ck.restore(_abstract(finished[1]))
    finally:
        ck.close()
    assert int(state["step"]) == 6
    (warning,) = logs
    assert "\n" not in warning and len(warning) < 600
    assert re.search(why, warning), warning
    assert f"{work / 'ckpt' / '8'} unreadable" in warning and f"using {work / 'ckpt' / '6'} instead" in warning
    assert not (work / "ckpt" / "8").exists() and (work / "ckpt-unreadable" / "8").is_dir()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Event loop is closed" not in err and "ERROR:absl" not in err


def test_no_usable_checkpoint_is_refused_in_one_line(tmp_path, tiny, finished, capfd):
    cfg, tr, va = tiny
    work = _copy(finished, tmp_path)
    _flip_a_byte(work / "ckpt" / "8")
    (work / "ckpt" / "6" / "default" / "_METADATA").write_text('{"tree_metadata": ')
    with pytest.raises(CheckpointError) as e:
        train(cfg, tr, va, work, progress=False, log=lambda m: None)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{work / 'ckpt'}: no checkpoint restores (")
    assert f"{work / 'ckpt' / '8'}/default/d/" in msg and "DATA_LOSS" in msg
    assert f"{work / 'ckpt' / '6'}/default/_METADATA: not valid JSON" in msg
    assert msg.endswith(f"move {work / 'ckpt'} away to train from scratch")
    assert sorted(p.name for p in (work / "ckpt").iterdir()) == ["6", "8"]  # nothing moved, nothing overwritten
    assert "Event loop is closed" not in capfd.readouterr().err


def test_checkpoint_of_another_model_config_names_the_fields(tmp_path, tiny, finished):
    cfg, tr, va = tiny
    work = _copy(finished, tmp_path)
    wider = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lstm_hidden=12))
    with pytest.raises(CheckpointError, match=r"no checkpoint restores \(.*; this config differs from "
                                              r".*config.json in model.lstm_hidden \(8 -> 12\); train in another"):
        train(wider, tr, va, work, progress=False, log=lambda m: None)


def test_finished_run_with_more_epochs_says_what_it_does(tmp_path, tiny, finished):
    cfg, tr, va = tiny
    work = _copy(finished, tmp_path)
    logs = []
    state = train(cfg, tr, va, work, progress=False, log=logs.append)  # same config: restored, not trained
    assert logs == [f"{work}: already trained to step 8 (2 epochs); restored, nothing to train"]
    assert int(state["step"]) == 8
    more = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=3))
    logs = []
    state = train(more, tr, va, work, progress=False, log=logs.append)
    (line,) = logs
    lr = cfg.train.lr
    at = lambda step, total: lr * ((1 - cfg.train.lr_final) * 0.5 * (1 + np.cos(np.pi * step / total)) + cfg.train.lr_final)  # noqa: E731
    assert line == (f"{work}: resuming from step 8 (epoch 2), where the earlier run of 2 epochs ended, and training to "
                    f"3 epochs (step 12); the cosine learning rate now decays over 12 steps instead of 8: "
                    f"{at(8, 12):.3g} at step 8 (the earlier schedule was at {at(8, 8):.3g}), so the result is not "
                    f"that of a 3-epoch run from scratch")
    assert int(state["step"]) == 12
    assert [r["epoch"] for r in read_metrics(work / "metrics.jsonl")] == [1, 2, 3]
    # fewer epochs than the checkpoint holds: refused, not silently the longer run
    with pytest.raises(CheckpointError, match=r"checkpoint is at step 12 \(epoch 3\), past this config's 2 epochs "
                                              r"\(step 8\); train in another work dir"):
        train(cfg, tr, va, work, progress=False, log=lambda m: None)


def test_second_training_in_the_same_work_dir_is_refused(tmp_path, tiny, finished):
    cfg, tr, va = tiny
    work = _copy(finished, tmp_path)
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; sys.path.insert(0, sys.argv[2]); from ctxjax.checkpoints import "
                               "WorkDirLock; WorkDirLock(sys.argv[1]).acquire(); print('held', flush=True); "
                               "time.sleep(60)", str(work), str(ROOT)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(WorkDirInUseError) as e:
            train(cfg, tr, va, work, progress=False, log=lambda m: None)
        assert str(e.value) == f"work dir {work} is in use by another training (pid {holder.pid})"
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing anything: its lock went with it, the stale file does not block
    assert (work / ".lock").read_text().strip() == str(holder.pid)
    assert int(train(cfg, tr, va, work, progress=False, log=lambda m: None)["step"]) == 8
    lock = WorkDirLock(work).acquire()  # this process, another open file: refused as well
    try:
        with pytest.raises(WorkDirInUseError, match=rf"\(pid {os.getpid()}\)"):
            train(cfg, tr, va, work, progress=False, log=lambda m: None)
    finally:
        lock.release()


def test_metrics_jsonl_rules(tmp_path):
    path = tmp_path / "metrics.jsonl"
    good = [{"step": 4, "epoch": 1, "val_ade": 1.0}, {"step": 8, "epoch": 2, "val_ade": 0.5}]
    text = "".join(json.dumps(r) + "\n" for r in good)
    path.write_text(text)
    assert read_metrics(path) == good
    assert read_metrics(tmp_path / "none.jsonl") == []
    warnings = []
    path.write_text(text + '{"step": 12, "ep')  # cut short: dropped, with a warning
    assert read_metrics(path, warnings.append) == good
    assert warnings == [f"warning: {path}: line 3 is cut short (a training killed while writing it?); dropped"]
    path.write_bytes(text.encode() + b"\x00" * 40)  # zero-filled tail after a crash
    assert read_metrics(path, warnings.append) == good
    path.write_text(text + '{"step": 12, "ep\n')  # a complete line that is not JSON: not a cut, refused
    with pytest.raises(CheckpointError, match=r"metrics.jsonl: line 3: not a JSON record \(Unterminated string"):
        read_metrics(path)
    path.write_text(json.dumps(good[0]) + "\ngarbage\n" + json.dumps(good[1]))
    with pytest.raises(CheckpointError, match=r"metrics.jsonl: line 2: not a JSON record"):
        read_metrics(path)
    path.write_text(text + '{"step": "12"}\n')
    with pytest.raises(CheckpointError, match=r"metrics.jsonl: line 3: field 'step' must be an integer, got '12'"):
        read_metrics(path)
    path.write_text(text + "[1, 2]\n")
    with pytest.raises(CheckpointError, match=r"line 3: not a JSON record \(a JSON list, not an object\)"):
        read_metrics(path)
    path.write_text(text + '{"step": 12}')  # complete but without its newline: kept
    assert [r["step"] for r in read_metrics(path)] == [4, 8, 12]
    checkpoints.trim_metrics(path, 8)
    assert path.read_text() == text


def test_main_job_reports_a_busy_work_dir_in_one_line(tmp_path, capsys):
    """python train.py: a work dir whose model folder another training holds is one line and exit 2."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_ctxjax_train_launcher", ROOT / "train.py")
    main_script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(main_script)
    (tmp_path / "models" / "context").mkdir(parents=True)
    lock = WorkDirLock(tmp_path / "models" / "context").acquire()
    try:
        rc = main_script.main(["--config", str(ROOT / "configs" / "smoke.py"), "--workdir", str(tmp_path),
                               "--no-progress"])
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert rc == 2
    assert err == f"error: work dir {tmp_path / 'models' / 'context'} is in use by another training (pid {os.getpid()})\n"


def test_checkpoint_that_cannot_be_written_is_one_line(tmp_path, finished, monkeypatch):
    work = _copy(finished, tmp_path)
    ck = checkpoints.Checkpoints(work, log=lambda m: None)
    try:
        def full(*a, **k):
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(ck.mngr, "save", full)
        with pytest.raises(CheckpointError) as e:
            ck.save(10, finished[1])
    finally:
        ck.close()
    assert str(e.value) == (f"{work / 'ckpt' / '10'}: cannot write the checkpoint "
                            f"(OSError: [Errno 28] No space left on device)")


def _small_state():
    return {"params": {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.float32([7.0, 8.0])},
            "step": np.int32(5), "mask": np.array([True, False])}


def test_packed_checkpoint_round_trips_and_holds_one_array_per_dtype(tmp_path):
    state = _small_state()
    ck = checkpoints.Checkpoints(tmp_path, log=lambda m: None)
    try:
        ck.save(5, state)
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), state)
        back = ck.restore(abstract)
    finally:
        ck.close()
    assert jax.tree.structure(back) == jax.tree.structure(state)
    for a, b in zip(_leaves(back), _leaves(state)):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    meta = json.loads((tmp_path / "ckpt" / "5" / "default" / "_METADATA").read_text())["tree_metadata"]
    assert sorted(meta) == sorted(f"('{checkpoints.PACKED}', '{k}')" for k in ("layout", "float32", "int32", "bool"))


def test_packed_checkpoint_of_another_layout_with_the_same_sizes_is_refused(tmp_path):
    state = _small_state()
    ck = checkpoints.Checkpoints(tmp_path, log=lambda m: None)
    try:
        ck.save(5, state)
        # the same dtypes and sizes (a 3x2 kernel instead of 2x3): a byte-for-byte restore would succeed
        other = dict(state, params=dict(state["params"], a=state["params"]["a"].reshape(3, 2)))
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), other)
        with pytest.raises(CheckpointError, match=r"no checkpoint restores \(.*ckpt/5: holds another state than this "
                                                  r"config's \(1 leaves differ, \['params'\]\['a'\]: "
                                                  r"\[\[2, 3\], 'float32'\] -> \[\[3, 2\], 'float32'\]\)"):
            ck.restore(abstract)
    finally:
        ck.close()


def test_checkpoint_written_before_packing_still_restores(tmp_path):
    import orbax.checkpoint as ocp

    state = _small_state()
    mngr = ocp.CheckpointManager((tmp_path / "ckpt").absolute(), options=ocp.CheckpointManagerOptions(
        create=True, enable_async_checkpointing=False))
    mngr.save(5, args=ocp.args.StandardSave(state), force=True)  # one orbax array per leaf, as before packing
    mngr.close()
    ck = checkpoints.Checkpoints(tmp_path, log=lambda m: None)
    try:
        back = ck.restore(jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), state))
    finally:
        ck.close()
    for a, b in zip(_leaves(back), _leaves(state)):
        np.testing.assert_array_equal(a, b)
