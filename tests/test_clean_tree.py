"""The clean-tree check of tests/conftest.py sees what a test leaves behind, ignored folders included."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO, repo_changes


def test_repo_changes_sees_a_new_untracked_file_and_an_ignored_folder_or_file():
    before = repo_changes()
    if before is None:
        pytest.skip("not a git checkout")
    probe, ignored, folder = REPO / "clean-tree-probe.txt", REPO / "mlruns", REPO / "clean-tree-probe"
    assert not any(p.exists() for p in (probe, ignored, folder)), "leftovers of an earlier run; remove them"
    try:
        probe.write_text("left behind")
        (ignored / "1").mkdir(parents=True)
        (ignored / "1" / "meta.yaml").write_text("{}")
        folder.mkdir()
        (folder / "store.db").write_text("")  # ignored (*.db) in a folder that is not
        new = repo_changes() - before
        assert new == {"?? clean-tree-probe.txt", "!! mlruns/", "!! clean-tree-probe/store.db"}
    finally:
        probe.unlink(missing_ok=True)
        shutil.rmtree(ignored, ignore_errors=True)
        shutil.rmtree(folder, ignore_errors=True)
    assert repo_changes() == before


def test_a_sqlite_store_keeps_artifacts_beside_itself_not_in_the_working_directory(tmp_path, monkeypatch):
    from benchmark.tracking import RunStore

    workdir = tmp_path / "elsewhere"
    workdir.mkdir()
    monkeypatch.chdir(workdir)  # MLflow's own default would be ./mlruns/<experiment id> here
    run_store = RunStore(f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    experiment = run_store.experiment_id("probe")
    run = run_store.client.create_run(experiment)
    run_store.log_files(run.info.run_id, {"note.txt": b"hello"})
    assert list(workdir.iterdir()) == []
    assert run_store.read_artifact(run.info.run_id, "note.txt") == b"hello"
    assert len(list((tmp_path / "store" / "mlartifacts" / "probe").rglob("note.txt"))) == 1


def test_a_test_that_leaves_a_file_in_the_repository_fails(tmp_path):
    probe = REPO / "clean-tree-leftover.txt"
    assert not probe.exists(), "leftover of an earlier run; remove it"
    test_file = tmp_path / "test_leaves_a_file.py"
    test_file.write_text(
        "from pathlib import Path\n"
        "from tests.conftest import clean_tree  # noqa: F401  (the autouse check, as every test under tests/ has it)\n"
        f"def test_writes_into_the_repo():\n    Path({str(probe)!r}).write_text('oops')\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    try:
        command = [sys.executable, "-m", "pytest", str(test_file), "-q", "-p", "no:cacheprovider"]
        result = subprocess.run(
            [*command, "--rootdir", str(tmp_path)],
            capture_output=True,
            text=True,
            env=env,
            cwd=tmp_path,
        )
    finally:
        probe.unlink(missing_ok=True)
    assert result.returncode == 1, result.stdout
    assert "1 passed, 1 error" in result.stdout
    assert "the test left files in the repository" in result.stdout and "clean-tree-leftover.txt" in result.stdout
