"""A model folder holds data, not code: loading a crafted one runs nothing, and saving never writes through a link."""

from __future__ import annotations

import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.errors import ConfigError
from clue_ai.methods import Method, MethodContext
from clue_ai.methods.state import STATE_ARRAYS, STATE_JSON
from clue_ai.owned import UnsafePath
from clue_ai.testing.scenes import CLASSES, make_scene_dataset


class _Payload:
    """Unpickling this runs ``os.system``: it creates the file ``sentinel``."""

    def __init__(self, sentinel: Path):
        self.sentinel = sentinel

    def __reduce__(self):
        return (os.system, (f"touch {self.sentinel}",))


def _description(fmt: int) -> dict:
    return {
        "format": fmt,
        "method": "ipca-hmm",
        "params": {"audio_weight": 0.0},
        "classes": list(CLASSES),
        "preprocess": {},
    }


def _crafted_pickle_folder(folder: Path, sentinel: Path, fmt: int) -> Path:
    folder.mkdir()
    (folder / "method.json").write_text(json.dumps(_description(fmt)))
    (folder / "state.pkl").write_bytes(pickle.dumps(_Payload(sentinel)))
    return folder


@pytest.mark.parametrize("fmt", [2, 3])
def test_a_crafted_state_pkl_runs_nothing(tmp_path, fmt):
    sentinel = tmp_path / "pwned"
    folder = _crafted_pickle_folder(tmp_path / "crafted", sentinel, fmt)
    with pytest.raises(ConfigError) as error:
        Method.load(folder)
    assert not sentinel.exists()
    if fmt == 2:
        assert "older clue-ai" in str(error.value) and "clue-ai train" in str(error.value)
    else:
        assert "state.npz is missing" in str(error.value)


def test_evaluate_and_identify_on_a_crafted_folder_run_nothing(tmp_path):
    sentinel = tmp_path / "pwned"
    folder = _crafted_pickle_folder(tmp_path / "crafted", sentinel, 2)
    runner = CliRunner()
    for args in (["evaluate", str(folder), str(tmp_path)], ["identify", str(tmp_path), "--model", str(folder)]):
        result = runner.invoke(main, args)
        assert result.exit_code == 1 and not sentinel.exists(), result.output
        assert "retrain it" in result.output


def test_an_object_array_in_state_npz_is_not_unpickled(tmp_path):
    sentinel = tmp_path / "pwned"
    folder = tmp_path / "crafted"
    folder.mkdir()
    (folder / "method.json").write_text(json.dumps(_description(3)))
    (folder / STATE_JSON).write_text(json.dumps({"ipca": {"$array": "a0"}}))
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.array([_Payload(sentinel)], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(folder / STATE_ARRAYS, "w") as archive:
        archive.writestr("a0.npy", buffer.getvalue())
    with pytest.raises(ConfigError, match=r"state\.npz: cannot read"):
        Method.load(folder)
    assert not sentinel.exists()


def test_a_state_npz_that_is_no_archive_is_refused_without_a_hint_to_unpickle(tmp_path):
    folder = tmp_path / "damaged"
    folder.mkdir()
    (folder / "method.json").write_text(json.dumps(_description(3)))
    (folder / STATE_JSON).write_text("{}")
    (folder / STATE_ARRAYS).write_bytes(b"\x80\x04garbage")  # np.load would take it for a pickle
    with pytest.raises(ConfigError, match=r"state\.npz: not a NumPy \.npz archive") as error:
        Method.load(folder)
    assert "allow_pickle" not in str(error.value)


def _fitted_hmm() -> tuple[Method, list, MethodContext]:
    from baselines.ipca_hmm import IPCAHMM
    from clue_ai.testing import PREPROCESS

    ctx = MethodContext(classes=list(CLASSES), preprocess=PREPROCESS)
    train, test = make_scene_dataset(2, seed=0), make_scene_dataset(1, seed=1000)
    method = IPCAHMM({"audio_weight": 0.0, "n_components": 4, "covariance_type": "spherical"}).fit(train, ctx)
    return method, test, ctx


def test_a_saved_baseline_is_data_and_reloads_exactly(tmp_path):
    method, test, ctx = _fitted_hmm()
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "state.pkl").write_bytes(b"an older save")  # beside its method.json
    (tmp_path / "model" / "method.json").write_text("{}")
    folder = method.save(tmp_path / "model")
    assert sorted(p.name for p in folder.iterdir()) == sorted(["method.json", STATE_ARRAYS, STATE_JSON])
    loaded, _ = Method.load(folder)
    np.testing.assert_array_equal(loaded.predict_proba(test, ctx), method.predict_proba(test, ctx))


def test_a_save_cut_short_leaves_the_previous_model_whole_and_the_next_save_goes_through(tmp_path, monkeypatch):
    import clue_ai.methods.base as base

    method, test, ctx = _fitted_hmm()
    folder = method.save(tmp_path / "model")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    other = IPCAHMM_other()

    def killed(path, data):  # dies after the new state, before the new description
        raise KeyboardInterrupt

    monkeypatch.setattr(base, "write_json", killed)
    with pytest.raises(KeyboardInterrupt):
        other.save(folder)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # not the new weights under the old name
    other.save(folder)  # the interrupted save's staging folder is its own: cleared, not refused
    loaded, _ = Method.load(folder)
    np.testing.assert_array_equal(loaded.predict_proba(test, ctx), other.predict_proba(test, ctx))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def IPCAHMM_other() -> Method:
    """Another fitted model than :func:`_fitted_hmm`'s (other training episodes)."""
    from baselines.ipca_hmm import IPCAHMM
    from clue_ai.testing import PREPROCESS

    ctx = MethodContext(classes=list(CLASSES), preprocess=PREPROCESS)
    params = {"audio_weight": 0.0, "n_components": 4, "covariance_type": "spherical"}
    return IPCAHMM(params).fit(make_scene_dataset(2, seed=50), ctx)


def test_saving_into_a_symlinked_folder_is_refused(tmp_path):
    method, _, _ = _fitted_hmm()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "model").symlink_to(elsewhere)
    with pytest.raises(UnsafePath, match="is a symbolic link"):
        method.save(tmp_path / "model")
    assert not any(elsewhere.iterdir())


def test_a_state_that_is_not_data_is_refused_on_save(tmp_path):
    method, _, _ = _fitted_hmm()
    method._state = lambda: {"object": object()}
    with pytest.raises(ConfigError, match=r"state\.object: a object is not data"):
        method.save(tmp_path / "model")
