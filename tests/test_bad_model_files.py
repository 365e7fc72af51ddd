"""Model.load on bad model files: every class of problem is one ModelFileError "PATH: problem" naming the
header key or tensor, at load time (never a TypeError / KeyError, a failure in predict(), or a network
other than the one trained). Each bad file is a real exported smoke model (tests/conftest.py) with one
thing changed."""
import json
import re
import zipfile

import numpy as np
import pytest

from export.robot import runtime


@pytest.fixture(scope="module")
def source(smoke_models):
    """(header, {name: array}) of the exported context smoke model."""
    with np.load(smoke_models["context"][2], allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    return json.loads(bytes(data.pop("header")).decode()), data


def _blob(header):
    return np.frombuffer(json.dumps(header).encode(), np.uint8)


def _save(path, header, data):
    np.savez(path, header=_blob(header), **data)
    return path


def _refused(path, pattern):
    """Model.load(path) refuses with one line that starts with the path and matches pattern."""
    with pytest.raises(runtime.ModelFileError) as info:
        runtime.Model.load(path)
    msg = str(info.value)
    assert msg.startswith(str(path) + ": "), msg
    assert "\n" not in msg, msg
    assert re.search(pattern, msg), msg
    return msg


def _zip(path, members):
    """An archive of raw members {name: bytes} (stored, as np.savez writes them)."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, payload in members:
            zf.writestr(name, payload)
    return path


def _npy(a):
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def _members(header, data):
    return [("header.npy", _npy(_blob(header)))] + [(k + ".npy", _npy(v)) for k, v in sorted(data.items())]


# ---------------------------------------------------------------------------------------------- header

def _without(key):
    return lambda h: h.pop(key)


def _set(key, value):
    return lambda h: h.update({key: value})


def _clustering(key, value):
    return lambda h: h["clustering"].update({key: value})


HEADER_CASES = [  # (id, change to the header, the message names)
    ("list", None, r"header must be a JSON object, got a list"),
    ("magic", _set("magic", "CTXJAX-MODEL2"), r"magic 'CTXJAX-MODEL2'"),
    ("version-float", _set("format_version", 1.0), r"format version 1\.0 is not supported"),
    ("version-bool", _set("format_version", True), r"format version True is not supported"),
    *[("no-" + k, _without(k), r"header {} is missing".format(k)) for k in runtime.HEADER_REQUIRED],
    ("kind", _set("model_kind", "lstm"), r"header model_kind must be 'context' or 'free', got 'lstm'"),
    ("rate-0", _set("rate_hz", 0), r"header rate_hz must be a finite number > 0.*, got 0$"),
    ("rate-neg", _set("rate_hz", -2.5), r"header rate_hz must be a finite number > 0"),
    ("rate-nan", _set("rate_hz", float("nan")), r"header rate_hz must be a finite number > 0.*nan"),
    ("rate-inf", _set("rate_hz", float("inf")), r"header rate_hz must be"),
    ("rate-str", _set("rate_hz", "2.5"), r"header rate_hz must be.*'2\.5'"),
    ("rate-bool", _set("rate_hz", True), r"header rate_hz must be"),
    ("rate-huge", _set("rate_hz", 1e6), r"header rate_hz must be"),
    ("t_obs-1", _set("t_obs", 1), r"header t_obs must be an int in 2\.\."),
    ("t_obs-float", _set("t_obs", 4.0), r"header t_obs must be an int"),
    ("t_obs-huge", _set("t_obs", 10 ** 9), r"header t_obs must be an int"),
    ("t_pred-0", _set("t_pred", 0), r"header t_pred must be an int in 1\.\."),
    ("t_pred-str", _set("t_pred", "3"), r"header t_pred must be an int"),
    ("min_obs-0", _set("min_obs", 0), r"header min_obs must be an int in 1\.\.t_obs"),
    ("min_obs-above-t_obs", _set("min_obs", 5), r"header min_obs must be an int in 1\.\.t_obs \(4\)"),
    ("features-short", lambda h: h["feature_names"].pop(), r"header feature_names must be \['dx'"),
    ("features-other", lambda h: h["feature_names"].reverse(), r"header feature_names must be"),
    ("features-str", _set("feature_names", "dx,dy"), r"header feature_names must be"),
    ("classes-2", lambda h: h["context_classes"].pop(), r"header context_classes must be a list of 3 strings"),
    ("classes-int", _set("context_classes", [0, 1, 2]), r"header context_classes must be a list of 3 strings"),
    ("clustering-list", _set("clustering", [1.0, 2, 1.0]), r"header clustering must be an object"),
    ("eps-missing", lambda h: h["clustering"].pop("eps"), r"header clustering\.eps is missing"),
    ("eps-0", _clustering("eps", 0.0), r"header clustering\.eps must be a finite number > 0"),
    ("eps-str", _clustering("eps", "1"), r"header clustering\.eps must be"),
    ("min_samples-0", _clustering("min_samples", 0), r"header clustering\.min_samples must be an int >= 1"),
    ("min_samples-float", _clustering("min_samples", 2.5), r"header clustering\.min_samples must be an int"),
    ("vel_weight-neg", _clustering("vel_weight_s", -1.0), r"header clustering\.vel_weight_s must be a finite number >= 0"),
    ("clustering-extra", _clustering("metric", "l1"), r"header clustering key 'metric' is not a clustering parameter"),
    ("tensors-list", _set("tensors", []), r"header tensors must be an object"),
    ("tensor-shape-neg", lambda h: h["tensors"].update({"norm/traj_mean": [-4]}),
     r"header tensors\['norm/traj_mean'\] must be a shape"),
    ("tensor-shape-float", lambda h: h["tensors"].update({"norm/traj_mean": [4.0]}), r"header tensors\['norm/traj_mean'\]"),
    ("tensor-shape-str", lambda h: h["tensors"].update({"norm/traj_mean": "4"}), r"header tensors\['norm/traj_mean'\]"),
    ("tensor-name-newline", lambda h: h["tensors"].update({"norm/a\nb": None}), r"header tensors\['norm/a\\nb'\]"),
    ("tensor-unused", lambda h: h["tensors"].update({"norm/a\nb": [1]}), r"tensors missing: \['norm/a\\nb'\]"),
    # consistent-looking values that do not fit the weights: refused at load, not in predict()
    ("t_pred-other", _set("t_pred", 5), r"tensor norm/tgt_mean has shape \[3, 2\], the header's model needs \[5, 2\]"),
    ("t_obs-other", _set("t_obs", 6), r"tensor params/ctx_dense/kernel has shape \[44, 4\], the header's model needs \[66, 4\]"),
    ("kind-free", lambda h: h.update(model_kind="free", model=dict(h["model"], kind="free")),
     r"tensor 'params/ctx_dense/bias' is not part of the header's model"),
]


@pytest.mark.parametrize("change, pattern", [c[1:] for c in HEADER_CASES], ids=[c[0] for c in HEADER_CASES])
def test_bad_header_values_are_refused_naming_the_key(source, tmp_path, change, pattern):
    header, data = json.loads(json.dumps(source[0])), source[1]
    if change is None:
        header = [header]
    else:
        change(header)
    _refused(_save(tmp_path / "m.npz", header, data), pattern)


def _model(key, value):
    return lambda h: h["model"].update({key: value})


def _model_without(key):
    return lambda h: h["model"].pop(key)


def _model_v(key, value, version):
    return lambda h: h.update(format_version=version, model=dict(h["model"], **{key: value}))


OPTION_CASES = [
    ("unknown", _model_v("attention", True, 3), r"header model option 'attention' is unknown to this runtime"),
    ("dropout", _model("dropout", 0.2), r"header model option 'dropout' is unknown"),
    ("not-object", _set("model", "default"), r"header model must be an object"),
    *[("no-" + k, _model_without(k), r"header model\.{} is missing".format(k))
      for k in runtime.MODEL_REQUIRED],
    ("kind", _model("kind", "free"), r"header model\.kind 'free' disagrees with model_kind 'context'"),
    ("frame", _model_v("frame", "polar", 3), r"header model\.frame must be 'world' or 'heading', got 'polar'"),
    ("decoder", _model_v("decoder", "rnn", 3), r"header model\.decoder must be 'dense' or 'lstm'"),
    ("neighbours-neg", _model_v("neighbours", -1, 3), r"header model\.neighbours must be an int in 0\.\."),
    ("neighbours-huge", _model_v("neighbours", 10 ** 9, 3), r"header model\.neighbours must be an int in 0\.\."),
    ("neighbours-bool", _model_v("neighbours", True, 3), r"header model\.neighbours must be an int"),
    ("ensemble-0", _model_v("ensemble", 0, 3), r"header model\.ensemble must be an int >= 1"),
    ("cv_base", _model_v("cv_base", "magic", 3), r"header model\.cv_base must be one of 'last', 'kalman'"),
    ("lstm_hidden-str", _model("lstm_hidden", "8"), r"header model\.lstm_hidden must be an int >= 1, got '8'"),
    ("lstm_layers-0", _model("lstm_layers", 0), r"header model\.lstm_layers must be an int in 1\.\.100"),
    ("lstm_layers-huge", _model("lstm_layers", 10 ** 30), r"header model\.lstm_layers must be an int in 1\.\.100"),
    ("dense_hidden-long", _model("dense_hidden", [8] * 1000), r"header model\.dense_hidden must be a list of at most 100"),
    ("dense_hidden", _model("dense_hidden", [16, 0]),
     r"header model\.dense_hidden must be a list of at most 100 ints >= 1, got \[16, 0\]"),
    ("residual_cv-int", _model("residual_cv", 1), r"header model\.residual_cv must be true or false"),
    ("layer_norm-int", _model_v("layer_norm", 1, 3), r"header model\.layer_norm must be true or false"),
    ("ctx_clip-0", _model_v("ctx_clip", 0.0, 3), r"header model\.ctx_clip must be null or a finite number > 0"),
    # an option the file's version does not allow: a runtime of that version would compute another network
    ("v1-frame", _model_v("frame", "heading", 1), r"header model\.frame='heading' needs format version 2, the file says 1"),
    ("v1-ensemble", _model_v("ensemble", 2, 1), r"header model\.ensemble=2 needs format version 2"),
    ("v2-cv_base", _model_v("cv_base", "kalman", 2), r"header model\.cv_base='kalman' needs format version 3, the file says 2"),
    ("v4-still", _model_v("still_filter", True, 4), r"header model\.still_filter=True needs format version 5, the file says 4"),
    ("still-int", _model_v("still_filter", 1, 5), r"header model\.still_filter must be true or false"),
    ("v5-ar", _model_v("ar_filter", True, 5), r"header model\.ar_filter=True needs format version 6, the file says 5"),
    ("ar-int", _model_v("ar_filter", 1, 6), r"header model\.ar_filter must be true or false"),
    ("v5-slow", _model_v("slow_filter", True, 5), r"header model\.slow_filter=True needs format version 6, the file says 5"),
    ("slow-int", _model_v("slow_filter", 1, 6), r"header model\.slow_filter must be true or false"),
    ("v7-still-average", _model_v("still_average", True, 7),
     r"header model\.still_average=True needs format version 8, the file says 7"),
    ("still-average-int", _model_v("still_average", 1, 8), r"header model\.still_average must be true or false"),
    ("still-average-world", _model_v("still_average", True, 8), r"still_average needs frame 'heading' and modes 0"),
    # options and weights that disagree (a hand-edited header)
    ("gate-without-weights", _model_v("residual_gate", True, 2), r"tensors missing: \['params/gate/bias'"),
    ("layer-norm-without-weights", _model_v("layer_norm", True, 2), r"tensors missing: \['params/layer_norm/bias'"),
    ("fewer-layers", _model("lstm_layers", 1), r"tensor 'params/lstm_1/cell/hf/bias' is not part of the header's model"),
    ("narrower", _model("lstm_hidden", 4),
     r"tensor params/dense_0/kernel has shape \[12, 16\], the header's model needs \[8, 16\]"),
    ("ensemble-without-members", _model_v("ensemble", 2, 2),
     r"tensor params/.* has shape \[.*\], the header's model needs \[2, "),
    ("neighbours-without-weights", _model_v("neighbours", 2, 2), r"tensors missing: \['norm/nbr_mean'"),
]


@pytest.mark.parametrize("change, pattern", [c[1:] for c in OPTION_CASES], ids=[c[0] for c in OPTION_CASES])
def test_bad_model_options_are_refused_naming_the_option(source, tmp_path, change, pattern):
    header, data = json.loads(json.dumps(source[0])), source[1]
    change(header)
    _refused(_save(tmp_path / "m.npz", header, data), pattern)


def _leaves(h, prefix=()):
    """Key paths of every value in the header the runtime reads (not the metadata it does not)."""
    for k, v in (h.items() if isinstance(h, dict) else enumerate(h)):
        if prefix or k not in ("config", "normalisation", "training_data", "git_revision", "tensors"):
            yield prefix + (k,)
            if isinstance(v, (dict, list)):
                yield from _leaves(v, prefix + (k,))


def test_every_header_value_replaced_loads_or_is_refused(source, tmp_path, smoke_splits):
    """The class, not the cases: each value the runtime reads replaced by values of other types and
    ranges, or removed. The file is refused in one line, or it loads and predicts finite values."""
    header, data = source
    arrays, _ = smoke_splits["test"]
    w = {k: arrays[k][:3] for k in ("obs_xy", "obs_mask", "ctx", "nbr", "nbr_mask")}
    n_ok = n_refused = 0
    for path in list(_leaves(header)):
        for value in (None, True, -1, 0.5, 10 ** 30, float("nan"), "x", [], {}, "DELETE"):
            h = json.loads(json.dumps(header))
            d = h
            for k in path[:-1]:
                d = d[k]
            if value == "DELETE":
                if not isinstance(d, dict):
                    continue
                del d[path[-1]]
            else:
                d[path[-1]] = value
            f = _save(tmp_path / "m.npz", h, data)
            try:
                model = runtime.Model.load(f)
            except runtime.ModelFileError as e:
                assert str(e).startswith(str(f) + ": ") and "\n" not in str(e), (path, value, e)
                n_refused += 1
                continue
            pred, logits = model.predict_windows(w)  # loaded: it runs
            assert pred.shape == (3, model.t_pred, 2) and np.all(np.isfinite(pred)), (path, value)
            n_ok += 1
    assert n_refused > 300 and n_ok > 10  # e.g. min_obs 1, eps 0.5, a class name of "x" are fine


def test_every_version_at_or_above_the_lowest_loads(source, tmp_path):
    header, data = source
    assert header["format_version"] == 1
    for version in range(1, runtime.FORMAT_VERSION + 1):
        path = _save(tmp_path / "v{}.npz".format(version), dict(header, format_version=version), data)
        assert runtime.Model.load(path).header["format_version"] == version
    extra = {"norm/nbr_mean": np.zeros(4, np.float32), "norm/nbr_std": np.ones(4, np.float32)}  # as eval.bench.runtime writes
    tensors = dict(header["tensors"], **{k: [4] for k in extra})
    path = _save(tmp_path / "stats.npz", dict(header, tensors=tensors), dict(data, **extra))
    assert runtime.Model.load(path).k_neighbours == 0  # a statistic the options do not use changes nothing
    old = dict(header, model={k: v for k, v in header["model"].items() if k not in runtime.MODEL_DEFAULTS and k != "kind"})
    del old["min_obs"]  # a file of the first writer: no option keys, no min_obs
    assert runtime.Model.load(_save(tmp_path / "old.npz", old, data)).model_cfg["frame"] == "world"


def test_a_header_built_in_memory_is_checked_too(source):
    header, data = source
    params = {k[len("params/"):]: v for k, v in data.items() if k.startswith("params/")}
    norm = {k[len("norm/"):]: v for k, v in data.items() if k.startswith("norm/")}
    with pytest.raises(runtime.ModelFileError, match=r"^<memory>: header rate_hz must be"):
        runtime.Model(dict(header, rate_hz=0), params, norm)
    with pytest.raises(runtime.ModelFileError, match=r"^<memory>: tensors missing: \['params/traj_head/bias'\]"):
        runtime.Model(header, {k: v for k, v in params.items() if k != "traj_head/bias"}, norm)
    assert runtime.Model(header, params, norm).kind == "context"


# ---------------------------------------------------------------------------------------------- archive

def test_not_a_model_archive(source, tmp_path):
    np.save(tmp_path / "m.npy", np.zeros(3, np.float32))
    _refused(tmp_path / "m.npy", r"a single \.npy array, not a model file")
    (tmp_path / "m.txt").write_text("rate_hz: 2.5\n")
    _refused(tmp_path / "m.txt", r"not a readable model file \(BadZipFile")
    (tmp_path / "empty.npz").write_bytes(b"")
    _refused(tmp_path / "empty.npz", r"not a readable model file \(BadZipFile")
    _refused(tmp_path / "absent.npz", r"not a readable model file \(FileNotFoundError")
    (tmp_path / "dir.npz").mkdir()
    _refused(tmp_path / "dir.npz", r"not a readable model file \((IsADirectoryError|PermissionError)")
    np.savez(tmp_path / "nohead.npz", **source[1])
    _refused(tmp_path / "nohead.npz", r"no header; not a ctxjax model file")


def test_unlisted_and_odd_members_are_refused(source, tmp_path):
    header, data = source
    _refused(_save(tmp_path / "extra.npz", header, dict(data, **{"params/extra": np.zeros(4, np.float32)})),
             r"archive member 'params/extra' is not listed in header tensors")
    _refused(_zip(tmp_path / "txt.npz", _members(header, data) + [("README.txt", b"hello")]),
             r"archive member 'README\.txt' is not a \.npy array")
    with pytest.warns(UserWarning, match="Duplicate name"):
        _zip(tmp_path / "twice.npz", _members(header, data) + [("norm/traj_mean.npy", _npy(np.zeros(4, np.float32)))])
    _refused(tmp_path / "twice.npz", r"archive member 'norm/traj_mean\.npy' appears twice")
    missing = {k: v for k, v in data.items() if k != "norm/tgt_std"}
    _refused(_save(tmp_path / "missing.npz", header, missing), r"tensors missing: \['norm/tgt_std'\]")


def test_sizes_are_bounded_by_the_header_before_anything_is_read(source, tmp_path, monkeypatch):
    header, data = source
    name = "params/dense_0/kernel"
    big = _npy(data[name]) + b"\0" * (1 << 20)  # 1 MiB of trailing bytes after the listed array's data
    _zip(tmp_path / "big.npz", [m if m[0] != name + ".npy" else (m[0], big) for m in _members(header, data)])
    huge = np.zeros(1 << 18, np.float32)  # an unlisted member (1 MiB here; any size is refused alike)
    _zip(tmp_path / "unlisted.npz", _members(header, data) + [("params/huge.npy", _npy(huge))])
    header_big = dict(header, padding="x" * (runtime.MAX_HEADER_BYTES + 1))
    _zip(tmp_path / "bighead.npz", _members(header_big, data))

    read, real_load = [], np.load

    def load(f, *args, **kwargs):  # the members Model.load reads
        read.append(f.name)
        return real_load(f, *args, **kwargs)

    monkeypatch.setattr(np, "load", load)
    _refused(tmp_path / "big.npz", r"tensor params/dense_0/kernel is \d+ bytes in the archive, its shape \[12, 16\] "
                                   r"needs at most \d+")
    _refused(tmp_path / "unlisted.npz", r"archive member 'params/huge' is not listed in header tensors")
    assert read == ["header.npy", "header.npy"]  # only the headers were read
    _refused(tmp_path / "bighead.npz", r"header is \d+ bytes, more than the 1048576 a header may have")
    assert read == ["header.npy", "header.npy"]  # not even the header


def test_member_dtype_and_shape_come_from_its_own_npy_header(source, tmp_path, monkeypatch):
    header, data = source
    name = "params/dense_0/kernel"
    for tag, array, pattern in (
            ("int", data[name].astype(np.int32), r"tensor params/dense_0/kernel must be float32, got int32"),
            ("half", data[name].astype(np.float16), r"tensor params/dense_0/kernel must be float32, got float16"),
            ("object", np.array([None] * 4, dtype=object), r"tensor params/dense_0/kernel must be float32, got object"),
            ("shape", data[name].reshape(-1)[:100], r"tensor params/dense_0/kernel has shape \[100\], header says \[12, 16\]")):
        members = [m if m[0] != name + ".npy" else (m[0], _npy(array)) for m in _members(header, data)]
        _refused(_zip(tmp_path / "{}.npz".format(tag), members), pattern)
    members = _members(header, data)
    members[0] = ("header.npy", _npy(np.frombuffer(json.dumps(header).encode(), np.uint8).astype(np.float32)))
    _refused(_zip(tmp_path / "floathead.npz", members), r"header must be a 1-D uint8 array")


def test_damaged_archives(source, tmp_path):
    header, data = source
    path = _save(tmp_path / "good.npz", header, data)
    raw = bytearray(path.read_bytes())
    (tmp_path / "cut.npz").write_bytes(bytes(raw[:-200]))
    _refused(tmp_path / "cut.npz", r"not a readable model file \(BadZipFile")
    member = _npy(data["params/traj_head/kernel"])  # stored as is: one byte of its data flipped fails the CRC
    at = bytes(raw).find(member)
    assert at > 0
    raw[at + len(member) - 1] ^= 0xFF
    (tmp_path / "crc.npz").write_bytes(bytes(raw))
    _refused(tmp_path / "crc.npz", r"not a readable model file at params/traj_head/kernel \(BadZipFile: Bad CRC")
    for tag, blob, pattern in (("notjson", b"{rate_hz: 2.5}", r"header is not valid JSON"),
                               ("latin1", json.dumps(header).encode() + b"\xff", r"header is not valid JSON"),
                               ("deep", b"[" * 100000 + b"]" * 100000, r"header is not valid JSON")):
        members = _members(header, data)
        members[0] = ("header.npy", _npy(np.frombuffer(blob, np.uint8)))
        _refused(_zip(tmp_path / "{}.npz".format(tag), members), pattern)
