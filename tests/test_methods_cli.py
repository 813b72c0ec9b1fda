"""``clue-ai methods list/show`` and the registry's error messages for names and parameters."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.errors import ConfigError
from clue_ai.methods import available_methods, describe_params, get_method, make_method
from clue_ai.methods.base import validate_params


def run(*args: str):
    return CliRunner().invoke(main, list(args))


def test_list_json_shows_every_registered_method_with_its_parameters():
    result = run("methods", "list", "--json")
    assert result.exit_code == 0, result.output
    infos = {info["name"]: info for info in json.loads(result.output)}
    assert set(infos) == set(available_methods())
    assert {"ipca-hmm", "violet-lstm"} <= set(infos)
    hmm = {p["name"]: p for p in infos["ipca-hmm"]["params"]}
    assert hmm["audio_weight"]["default"] == 0.5
    assert hmm["audio_weight"]["type"] == "float"
    assert "auditory" in hmm["audio_weight"]["description"]
    assert hmm["covariance_type"]["type"].startswith("Literal[")
    violet = {p["name"]: p for p in infos["violet-lstm"]["params"]}
    assert violet["modalities"]["default"] == ["frames", "audio", "proprio"]
    assert violet["modalities"]["type"] == "list[Literal['frames', 'audio', 'proprio']]"
    assert infos["violet-lstm"]["class"] == "baselines.violet_lstm:VioletLSTM"


def test_list_table_names_methods_and_parameters():
    result = run("methods", "list")
    assert result.exit_code == 0, result.output
    for name in ("ipca-hmm", "violet-lstm", "n_components", "table_threshold", "audio_weight"):
        assert name in result.output


def test_show_prints_documentation_and_parameters():
    result = run("methods", "show", "ipca-hmm")
    assert result.exit_code == 0, result.output
    assert "baselines.ipca_hmm:IPCAHMM" in result.output
    assert "temperature" in result.output
    info = json.loads(run("methods", "show", "violet-lstm", "--json").output)
    assert [p["name"] for p in info["params"]] == [row[0] for row in describe_params(get_method("violet-lstm").Params)]


def test_show_unknown_method_lists_the_registered_ones():
    result = run("methods", "show", "no-such-method")
    assert result.exit_code == 1
    assert "unknown method 'no-such-method'" in result.output
    assert "ipca-hmm" in result.output and "violet-lstm" in result.output


def test_unknown_parameter_lists_the_valid_ones():
    with pytest.raises(ConfigError) as error:
        make_method("violet-lstm", {"hiden": 32})
    message = str(error.value)
    assert "unknown parameter(s) ['hiden']" in message
    assert "hidden (int, default 64)" in message


def test_ill_typed_parameter_names_field_and_value():
    with pytest.raises(ConfigError) as error:
        make_method("ipca-hmm", {"n_components": "many"})
    assert "n_components" in str(error.value) and "'many'" in str(error.value)
    with pytest.raises(
        ConfigError, match=r"modalities\.1: Input should be .frames., .audio. or .proprio. \(got .smell.\)"
    ):
        make_method("violet-lstm", {"modalities": ["frames", "smell"]})
    with pytest.raises(ConfigError, match="audio_weight"):
        validate_params(get_method("ipca-hmm"), {"audio_weight": 1.5})


def test_valid_parameters_are_applied():
    method = make_method("violet-lstm", {"hidden": 8, "modalities": ["frames"]})
    assert method.params.hidden == 8
    assert method.modalities == ("frames",)
    assert make_method("ipca-hmm", {"audio_weight": 0}).modalities == ("frames",)


def test_a_broken_plugin_is_listed_with_its_error(tmp_path, monkeypatch):
    """A distribution whose entry point cannot be imported must not hide the other methods."""
    dist_info = tmp_path / "broken_plugin-0.1.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist_info / "entry_points.txt").write_text("[clue_ai.methods]\nbroken = no_such_module_here:Method\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    result = run("methods", "list", "--json")
    assert result.exit_code == 0, result.output
    infos = {info["name"]: info for info in json.loads(result.output)}
    assert "failed to load" in infos["broken"]["error"] and "no_such_module_here" in infos["broken"]["error"]
    assert "params" in infos["ipca-hmm"]
    shown = run("methods", "show", "broken")
    assert shown.exit_code == 1 and "method 'broken' (no_such_module_here:Method) failed to load" in shown.output


def test_listing_methods_does_not_import_torchvision():
    """torchvision pulls in ``torch._dynamo`` (about 2 s a process); listing methods and loading their
    classes build no trunk and must not pay it. A subprocess, since this test process imported it long ago."""
    probe = (
        "import sys\n"
        "from clue_ai.cli import main\n"
        "from clue_ai.methods import available_methods, get_method\n"
        "main(['methods', 'list', '--json'], standalone_mode=False)\n"
        "[get_method(name) for name in available_methods()]\n"
        "print(sorted(m for m in ('torchvision', 'torch._dynamo') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
