"""Atomic, heartbeated claims on work, kept in the MLflow tracking store itself.

Several processes may share one store (two ``bench run`` drivers, tuning workers): a run, or a
variant's parent run, is claimed before it is done, so it is never done by two live processes at
once, and a killed process's claims are taken over rather than waited on forever.
"""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import RESOURCE_ALREADY_EXISTS, RESOURCE_DOES_NOT_EXIST, ErrorCode
from mlflow.tracking import MlflowClient

CLAIM_PREFIX = "clue-ai-claim"
HEARTBEAT_S = 15.0  # how often a live process refreshes its claims
EXPIRE_S = 120.0  # a claim not refreshed for this long belongs to a dead process and may be taken over

log = logging.getLogger("clue_ai.bench")


def claim_name(scope: str, key: str, generation: int | str) -> str:
    """The registered model that is generation ``generation`` of the claim on ``key`` (``""``: their prefix)."""
    return f"{CLAIM_PREFIX}.{scope}.{hashlib.sha256(key.encode()).hexdigest()[:16]}.{generation}"


def _generation(name: str) -> int:
    return int(name.rsplit(".", 1)[1])


class Claims:
    """Atomic, heartbeated claims on work, kept in the tracking store itself.

    A claim is an MLflow *registered model* named ``clue-ai-claim.<scope>.<key digest>.<generation>``:
    the one MLflow entity whose name is unique in every backend (SQLite, PostgreSQL behind an
    ``mlflow server``, ...), created atomically (a second create fails with RESOURCE_ALREADY_EXISTS),
    whose tags can be updated and which is really deleted. So claiming needs nothing beyond the
    tracking URI every process already has. The holder's thread refreshes a ``heartbeat`` tag every
    :data:`HEARTBEAT_S`; a claim is dead when its heartbeat is older than :data:`EXPIRE_S`, or at once
    when its owner is a process of this host that no longer exists (a killed run resumes without
    waiting). A dead claim is taken over by creating the next generation — again atomic, so exactly
    one process takes it over. Released claims are deleted.
    """

    def __init__(self, client: MlflowClient, heartbeat_s: float = HEARTBEAT_S, expire_s: float = EXPIRE_S):
        self.client = client
        self.heartbeat_s = heartbeat_s
        self.expire_s = expire_s
        self.owner = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._held: set[str] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def acquire(self, scope: str, key: str) -> str | None:
        """Claim ``key`` within ``scope``: the claim's name, or None while a live process holds it."""
        current = sorted(self._search(claim_name(scope, key, "")), key=lambda model: _generation(model.name))
        if current and self._alive(current[-1].tags):
            return None
        name = claim_name(scope, key, _generation(current[-1].name) + 1 if current else 0)
        tags = {"owner": self.owner, "heartbeat": repr(time.time()), "key": key[:4000]}
        try:
            self.client.create_registered_model(name, tags=tags)
        except MlflowException as error:
            if error.error_code in _LOST_RACE:  # another process created (or created and released) it first
                return None
            raise
        with self._lock:
            self._held.add(name)
            if self._thread is None:  # the heartbeat runs while this process holds a claim
                self._stop.clear()
                self._thread = threading.Thread(target=self._beat, name="clue-ai-claims", daemon=True)
                self._thread.start()
        for dead in current:  # taken over: the dead generations go
            self._delete(dead.name)
        return name

    def release(self, name: str) -> None:
        with self._lock:
            self._held.discard(name)
        self._delete(name)

    @contextmanager
    def exclusive(self, scope: str, key: str, timeout_s: float | None = None) -> Iterator[None]:
        """Hold the claim on ``key`` for the block, waiting while another live process holds it."""
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else 2 * self.expire_s)
        while (name := self.acquire(scope, key)) is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{key!r} stayed claimed by another process for {timeout_s or 2 * self.expire_s} s")
            time.sleep(0.2)
        try:
            yield
        finally:
            self.release(name)

    def close(self) -> None:
        """Stop the heartbeat and release every claim still held (an interrupted process frees its work)."""
        self._stop.set()
        with self._lock:
            thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=self.heartbeat_s + 5)
        with self._lock:
            held, self._held = list(self._held), set()
        for name in held:
            self._delete(name)

    def _alive(self, tags: Mapping[str, str]) -> bool:
        try:
            fresh = time.time() - float(tags.get("heartbeat", "0")) < self.expire_s
        except ValueError:
            return False
        host, _, rest = tags.get("owner", "").partition(":")
        pid = rest.partition(":")[0]
        if fresh and host == socket.gethostname() and pid.isdigit() and tags.get("owner") != self.owner:
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                return False  # a process of this host that has gone (kill -9): no need to wait
            except PermissionError:
                pass
        return fresh

    def _search(self, prefix: str) -> list:
        models, token = [], None
        while True:
            page = self.client.search_registered_models(
                filter_string=f"name LIKE '{prefix}%'", max_results=1000, page_token=token
            )
            models += list(page)
            token = page.token
            if not token:
                return models

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            with self._lock:
                held = list(self._held)
                if not held:  # nothing left to keep alive: the next acquire starts a new beat
                    self._thread = None
                    return
            for name in held:
                try:
                    self.client.set_registered_model_tag(name, "heartbeat", repr(time.time()))
                except MlflowException as error:
                    with self._lock:
                        released = name not in self._held
                    if not released:  # the store was briefly unreachable: the next beat retries
                        log.warning("could not refresh claim %s: %s", name, error)

    def _delete(self, name: str) -> None:
        try:
            self.client.delete_registered_model(name)
        except MlflowException as error:
            if error.error_code != _NOT_FOUND:
                raise


_NOT_FOUND = ErrorCode.Name(RESOURCE_DOES_NOT_EXIST)
_LOST_RACE = (ErrorCode.Name(RESOURCE_ALREADY_EXISTS), _NOT_FOUND)
