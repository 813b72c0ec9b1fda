"""MLflow bookkeeping for benchmark runs: one experiment per spec, a parent run per variant, a child per seed.

The tracking URI is always set explicitly: by default a local SQLite store (MLflow's current
default backend) in the working directory, or a server given with ``--tracking-uri``. Experiments
and parent runs are created by the driver, and their ids handed to workers, because parallel
workers racing to create the same experiment is a known MLflow failure. Child runs carry the
run's ``config_hash`` as a tag: a finished child with the same hash means the run is already
recorded; unfinished ones (a killed run) are deleted before the run is redone, so nothing is
duplicated.

Several processes may share one store (two ``bench run`` drivers, tuning workers). Two things make that
safe: a database store is created and migrated once, under :func:`database_lock`, before it is used;
and work is *claimed* (:class:`benchmark.claims.Claims`) before it is done, so a run or a parent run is
never done by two live processes at once.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, Param, RunStatus, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NAME

from benchmark.claims import Claims
from benchmark.settings import DEFAULT_ARTIFACTS, DEFAULT_DB, resolve_tracking_uri  # noqa: F401 (re-exported)
from clue_ai.errors import ConfigError
from clue_ai.settings import sqlite_path

# The suite shows its own progress, and its stdout carries results (JSON with --json): MLflow's download
# bars and "View run at" links would be mixed into it.
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")

MAX_BATCH = 900  # MLflow accepts at most 1000 entities per log_batch call
_PG_LOCK_KEY = 0x636C7565  # the PostgreSQL advisory lock that serialises store creation ("clue")


@contextmanager
def database_lock(url: str) -> Iterator[None]:
    """Hold a lock that serialises creating and migrating the database store at ``url``.

    MLflow and Optuna create their tables (and run Alembic migrations) on first use; two processes
    doing that at once on a new database collide (Alembic: "Online migration expected to match one
    row"). A SQLite file gets a file lock beside it (``mlflow.db.lock``); PostgreSQL an advisory lock
    taken on the server; anything else (an ``http://`` tracking server migrates itself when it starts,
    other databases) needs none and gets none.
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        parsed = make_url(url)
    except ArgumentError:  # not a database URL (a file path): nothing to serialise
        yield
        return
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        from filelock import FileLock

        path = Path(parsed.database)
        path.parent.mkdir(parents=True, exist_ok=True)
        with FileLock(str(path) + ".lock"):
            yield
    elif parsed.get_backend_name() == "postgresql":
        from sqlalchemy import create_engine, text
        from sqlalchemy.pool import NullPool

        engine = create_engine(parsed, poolclass=NullPool)
        try:
            with engine.connect() as connection:
                connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": _PG_LOCK_KEY})
                try:
                    yield
                finally:
                    connection.execute(text("SELECT pg_advisory_unlock(:key)"), {"key": _PG_LOCK_KEY})
        finally:
            engine.dispose()
    else:
        yield


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested mapping → ``{"a.b": "value"}`` strings, as MLflow params want them."""
    flat: dict[str, str] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, f"{name}."))
        elif isinstance(value, (list, tuple, dict, bool)) or value is None:
            flat[name] = json.dumps(value)
        else:
            flat[name] = str(value)
    return flat


class RunStore:
    """The benchmark's runs in an MLflow store: a thin, explicit wrapper around :class:`MlflowClient` for the
    runner, the executor and the renderer."""

    def __init__(self, tracking_uri: str, artifact_root: str | None = None, create: bool = True):
        """``create=False`` (the renderer): a SQLite store that does not exist is an error, not a new empty one."""
        self.tracking_uri = tracking_uri
        self.artifact_root = artifact_root
        database = sqlite_path(tracking_uri)
        if not create and database is not None and not database.is_file():
            raise ConfigError(f"no MLflow store at {database} (--tracking-uri; default: mlflow.db in this folder)")
        try:
            with database_lock(tracking_uri):  # the store (and its registry tables) created and migrated once
                self.client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
                if "://" in tracking_uri and not tracking_uri.startswith(("http://", "https://")):
                    self.client.search_registered_models(max_results=1)
        except MlflowException as error:  # an unknown scheme, an unreachable database
            raise ConfigError(f"--tracking-uri {tracking_uri!r}: {error.message}") from error

    @cached_property
    def claims(self) -> Claims:
        """This process's claims on work in the store (started on first use)."""
        return Claims(self.client)

    # ---- driver side -------------------------------------------------------------------------

    def experiment_id(self, name: str, create: bool = True) -> str | None:
        """The id of the experiment ``name``; created when absent, its artifacts under the artifact root or,
        for a SQLite store, in ``mlartifacts/`` beside the database: MLflow's own default would be
        ``./mlruns`` in whatever folder the process happens to run in. A server keeps its own."""
        experiment = self.client.get_experiment_by_name(name)
        if experiment is not None:
            if experiment.lifecycle_stage == "deleted":
                self.client.restore_experiment(experiment.experiment_id)
            return experiment.experiment_id
        if not create:
            return None
        root = self.artifact_root
        database = sqlite_path(self.tracking_uri)
        if root is None and database is not None:
            root = (database.parent / DEFAULT_ARTIFACTS).as_uri()
        location = f"{root.rstrip('/')}/{name}" if root else None
        try:
            return self.client.create_experiment(name, artifact_location=location)
        except MlflowException:  # another process created it a moment ago
            experiment = self.client.get_experiment_by_name(name)
            if experiment is None:
                raise
            return experiment.experiment_id

    def parent_run_id(self, experiment_id: str, variant_hash: str, name: str, tags: Mapping[str, str]) -> str:
        """The variant's parent run (found by its hash, or created by one process only: under a claim)."""
        found = self._parent(experiment_id, variant_hash)
        if found is not None:
            return found
        with self.claims.exclusive(experiment_id, f"parent:{variant_hash}"):
            found = self._parent(experiment_id, variant_hash)
            return found if found is not None else self._create_parent(experiment_id, variant_hash, name, tags)

    def _parent(self, experiment_id: str, variant_hash: str) -> str | None:
        found = self.client.search_runs(
            [experiment_id], filter_string=f"tags.variant_hash = '{variant_hash}' and tags.role = 'variant'"
        )
        return found[0].info.run_id if found else None

    def _create_parent(self, experiment_id: str, variant_hash: str, name: str, tags: Mapping[str, str]) -> str:
        run = self.client.create_run(
            experiment_id,
            run_name=name,
            tags={**tags, "variant_hash": variant_hash, "role": "variant", MLFLOW_RUN_NAME: name},
        )
        self.client.set_terminated(run.info.run_id, RunStatus.to_string(RunStatus.FINISHED))
        return run.info.run_id

    def finished_hashes(self, experiment_id: str) -> set[str]:
        """Config hashes of the experiment's finished seed runs."""
        runs = self._children([experiment_id], "attributes.status = 'FINISHED'")
        return {r.data.tags["config_hash"] for r in runs}

    def finished_by_hash(self, config_hash: str | None = None) -> dict[str, Any]:
        """Every finished seed run of every experiment, or only those of ``config_hash``, by config hash (the
        first recorded wins)."""
        experiments = [e.experiment_id for e in self.client.search_experiments()]
        condition = "attributes.status = 'FINISHED'"
        if config_hash is not None:
            condition = f"tags.config_hash = '{config_hash}' and {condition}"
        found: dict[str, Any] = {}
        for run in sorted(self._children(experiments, condition), key=lambda r: r.info.start_time):
            found.setdefault(run.data.tags["config_hash"], run)
        return found

    def copy_run(
        self,
        source: Any,
        experiment_id: str,
        parent_id: str,
        name: str,
        tags: Mapping[str, str],
        more_metrics: Callable[[Mapping[str, bytes]], Mapping[str, float]] | None = None,
    ) -> str:
        """Record an already finished run of the same config under another experiment: its params,
        metrics and artifacts, tagged ``copied_from`` (identical configs give identical results), and
        ``more_metrics(artifacts)``: what the copying spec records that the source's did not (detection's)."""
        own = {k: v for k, v in source.data.tags.items() if not k.startswith("mlflow.") and k != "role"}
        with self.child_run(
            experiment_id, parent_id, name, {**own, **tags, "copied_from": source.info.run_id}
        ) as run_id:
            names = [a.path for a in self.client.list_artifacts(source.info.run_id) if not a.is_dir]
            files = {n: self.read_artifact(source.info.run_id, n) for n in names}
            extra = more_metrics(files) if more_metrics is not None else {}
            self.log(run_id, params=source.data.params, metrics={**source.data.metrics, **extra})
            self.log_files(run_id, files)
        return run_id

    def is_recorded(self, experiment_id: str, config_hash: str) -> bool:
        """Whether a finished seed run of ``config_hash`` is in the experiment (asked again just before running)."""
        return bool(
            self._children([experiment_id], f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'")
        )

    def delete_unfinished(self, experiment_id: str, config_hash: str) -> int:
        """Delete the seed runs of ``config_hash`` that never finished (killed or failed), so that the rerun
        leaves no duplicate. Only the holder of the run's claim calls it: a live run is never deleted."""
        runs = self._children(
            [experiment_id], f"tags.config_hash = '{config_hash}' and attributes.status != 'FINISHED'"
        )
        for run in runs:
            self.client.delete_run(run.info.run_id)
        return len(runs)

    def _children(self, experiment_ids: list[str], condition: str) -> list:
        runs, token = [], None
        while True:
            page = self.client.search_runs(
                experiment_ids,
                filter_string=f"tags.role = 'seed' and {condition}",
                max_results=1000,
                page_token=token,
            )
            runs += list(page)
            token = page.token
            if not token:
                return runs

    # ---- worker side -------------------------------------------------------------------------

    @contextmanager
    def child_run(self, experiment_id: str, parent_id: str, name: str, tags: Mapping[str, str]) -> Iterator[str]:
        """A seed run under ``parent_id``: FINISHED when the block completes, FAILED (kept for the
        error message, deleted on resume) when it raises."""
        run = self.client.create_run(
            experiment_id,
            run_name=name,
            tags={**tags, "role": "seed", MLFLOW_PARENT_RUN_ID: parent_id, MLFLOW_RUN_NAME: name},
        )
        run_id = run.info.run_id
        try:
            yield run_id
        except BaseException as error:
            self.client.set_tag(run_id, "error", f"{type(error).__name__}: {error}"[:4000])
            self.client.set_terminated(run_id, RunStatus.to_string(RunStatus.FAILED))
            raise
        self.client.set_terminated(run_id, RunStatus.to_string(RunStatus.FINISHED))

    def log(
        self,
        run_id: str,
        params: Mapping[str, str] | None = None,
        metrics: Mapping[str, float] | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> None:
        entities: list[Any] = [Param(k, v) for k, v in (params or {}).items()]
        entities += [Metric(k, float(v), 0, 0) for k, v in (metrics or {}).items()]
        entities += [RunTag(k, str(v)) for k, v in (tags or {}).items()]
        for start in range(0, len(entities), MAX_BATCH):
            chunk = entities[start : start + MAX_BATCH]
            self.client.log_batch(
                run_id,
                params=[e for e in chunk if isinstance(e, Param)],
                metrics=[e for e in chunk if isinstance(e, Metric)],
                tags=[e for e in chunk if isinstance(e, RunTag)],
            )

    def log_files(self, run_id: str, files: Mapping[str, bytes]) -> None:
        """Upload in-memory artifacts (name → bytes) to the run."""
        with tempfile.TemporaryDirectory() as folder:
            for name, content in files.items():
                path = Path(folder) / name
                path.write_bytes(content)
                self.client.log_artifact(run_id, str(path))

    # ---- renderer side -----------------------------------------------------------------------

    def finished_runs(self, experiment_name: str) -> list:
        """Every finished seed run of the experiment (empty if it does not exist)."""
        experiment_id = self.experiment_id(experiment_name, create=False)
        if experiment_id is None:
            return []
        return self._children([experiment_id], "attributes.status = 'FINISHED'")

    def read_artifact(self, run_id: str, name: str) -> bytes:
        with tempfile.TemporaryDirectory() as folder:
            local = self.client.download_artifacts(run_id, name, folder)
            return Path(local).read_bytes()
