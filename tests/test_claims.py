"""Claims on work in the tracking store: atomic, heartbeated, taken over only when their owner is dead."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from benchmark.claims import CLAIM_PREFIX, Claims, claim_name
from benchmark.tracking import RunStore


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> MlflowClient:
    return RunStore(f"sqlite:///{tmp_path_factory.mktemp('claims') / 'mlflow.db'}").client  # migrated once


@pytest.fixture
def client(store) -> MlflowClient:
    """The store, with no claims in it before and after the test."""
    yield store
    for name in _claims(store):
        store.delete_registered_model(name)


def _claims(client: MlflowClient) -> dict[str, dict[str, str]]:
    return {m.name: m.tags for m in client.search_registered_models(f"name LIKE '{CLAIM_PREFIX}.%'")}


def _foreign_claim(client: MlflowClient, owner: str, heartbeat: float) -> str:
    """Generation 0 of the claim on key "k" in scope "1", held by ``owner`` (as another process would)."""
    name = claim_name("1", "k", 0)
    client.create_registered_model(name, tags={"owner": owner, "heartbeat": repr(heartbeat)})
    return name


def test_a_live_claim_is_exclusive_until_released(client):
    first, second = Claims(client), Claims(client)
    name = first.acquire("1", "k")
    assert name == claim_name("1", "k", 0)
    assert second.acquire("1", "k") is None  # held by a live process
    assert second.acquire("2", "k") is not None  # another scope, another claim
    first.release(name)
    assert second.acquire("1", "k") is not None
    second.close()
    assert not _claims(client)  # close releases everything still held


def test_a_claim_of_a_dead_process_of_this_host_is_taken_over_at_once_and_once(client):
    gone = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True).stdout)
    _foreign_claim(client, f"{socket.gethostname()}:{gone}:x", heartbeat=time.time())  # fresh, but its owner died
    taker, rival = Claims(client), Claims(client)
    taken = taker.acquire("1", "k")
    assert taken == claim_name("1", "k", 1)
    assert rival.acquire("1", "k") is None
    assert list(_claims(client)) == [taken]  # the dead generation is gone
    taker.close()


@pytest.mark.parametrize(("age", "taken"), [(5.0, False), (61.0, True)])
def test_a_claim_of_another_host_lives_as_long_as_its_heartbeat(client, age, taken):
    _foreign_claim(client, "another-host:1:x", heartbeat=time.time() - age)
    claims = Claims(client, expire_s=60)
    assert (claims.acquire("1", "k") is not None) == taken
    claims.close()


def test_the_heartbeat_keeps_a_claim_fresh(client):
    claims = Claims(client, heartbeat_s=0.1)
    name = claims.acquire("1", "k")
    first = float(_claims(client)[name]["heartbeat"])
    time.sleep(0.6)
    assert float(_claims(client)[name]["heartbeat"]) > first
    claims.close()


def test_exclusive_waits_for_the_holder(client):
    holder, waiter = Claims(client), Claims(client)
    name = holder.acquire("1", "k")
    with pytest.raises(TimeoutError, match="stayed claimed"), waiter.exclusive("1", "k", timeout_s=0.5):
        pass
    holder.release(name)
    with waiter.exclusive("1", "k"):
        assert len(_claims(client)) == 1
    assert not _claims(client)


def test_a_claim_released_while_its_heartbeat_runs_is_not_reported(client, caplog):
    """The beat copies the held names, then refreshes them: a claim released (deleted) in between is not
    an unreachable store and must not print a warning; a held claim that cannot be refreshed still does."""
    claims = Claims(client, heartbeat_s=0.05)
    released, held = claims.acquire("1", "a"), claims.acquire("1", "b")
    refresh = client.set_registered_model_tag

    def release_first(name, key, value):
        if name == released:
            claims.release(released)  # lands between the beat's copy and its refresh
        elif name == held:
            raise MlflowException("store unreachable")
        return refresh(name, key, value)

    with caplog.at_level("WARNING", logger="clue_ai.bench"):
        client.set_registered_model_tag = release_first
        try:
            time.sleep(0.3)
        finally:
            del client.set_registered_model_tag
            claims.close()
    messages = [r.getMessage() for r in caplog.records]
    assert any(held in m for m in messages)
    assert not any(released in m for m in messages)
