"""Running compare and train on a Dask cluster: the results equal the local ones, a worker
that dies mid-run loses nothing, a task that loses its worker on every try is recorded as
failed, TLS with temporary certificates, and the checks of the cluster settings.

Every cluster here is a LocalCluster of worker processes bound to 127.0.0.1 with the
dashboard off (never the in-process cluster, which probes a public address).
"""

from __future__ import annotations

import re

import pytest

from toolkit.cli import main
from toolkit.config import load_config
from toolkit.errors import ConfigError, ToolkitError
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.executor import Executor, check_address, make_executor, tls_security
from toolkit.evaluation.results import load_results
from toolkit.evaluation.train import run_train

distributed = pytest.importorskip("distributed")

QUIET = {"log": lambda *a, **k: None}
#: what a synthesis's timing measures: the machine, not the selection
TIMINGS = ("select_seconds", "rtf")


def small_cfg(db_path, **extra):
    ov = {"corpus": {"db": str(db_path)}, "features": {"names": ["pca"]},
          "selectors": {"names": ["greedy", "viterbi"]},
          "metrics": {"bootstrap": 100, "scatter_samples": 200, "strip_frames": 8},
          "split": {"test_fraction": 0.25}, "report": {"videos": 0}}
    for k, v in extra.items():
        ov.setdefault(k, {}).update(v)
    return load_config(overrides=ov)


def scores(res) -> dict:
    """Per combination and sequence everything but the timings."""
    return {k: {s: {m: v for m, v in d.items() if m not in TIMINGS}
                for s, d in c["sequences"].items()}
            for k, c in res["combinations"].items()}


def means(res) -> dict:
    return {k: {m: v for m, v in d.items() if m not in TIMINGS}
            for k, d in res["summary"]["means"].items()}


def assert_scores_as_local(res, local):
    """A few scores of every combination and sequence equal the local run's (to 1e-5: a
    results file's round trip)."""
    def few(r, wrap=lambda x: x):
        return {k: {s: {m: wrap(d[m]) for m in ("height_rmse", "pixel_rmse", "frames")}
                    for s, d in c["sequences"].items()}
                for k, c in r["combinations"].items()}

    assert few(res) == few(local, lambda x: pytest.approx(x, rel=1e-5))


def local_cluster(n=2, **kw):
    return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                    host="127.0.0.1", dashboard_address=None, **kw)


@pytest.fixture(scope="module")
def client():
    with local_cluster() as cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(2, timeout=120)
        yield c


@pytest.fixture(scope="module")
def local_results(small_corpus_path):
    return run_compare(small_cfg(small_corpus_path), jobs=1, **QUIET)


# --------------------------------------------------------------------------------------
# results on a cluster
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_compare_on_a_local_cluster_equals_the_local_run(client, small_corpus_path,
                                                         local_results):
    ex = Executor(client=client)
    res = run_compare(small_cfg(small_corpus_path), executor=ex, **QUIET)
    assert ex.workers() == 2
    assert res["split"] == local_results["split"]
    assert scores(res) == scores(local_results)
    assert means(res) == means(local_results)
    def best(r):  # the timings' best is the machine's, not the data's
        return {m: b for m, b in r["summary"]["best"].items() if m not in TIMINGS}

    assert best(res) == best(local_results)
    assert all(c["status"] == "ok" for c in res["combinations"].values())
    # the shared light database and feature matrix were scattered once and released
    ex.close()
    assert not ex._shared


@pytest.mark.slow
def test_independent_feature_fits_run_on_the_workers(client, small_corpus_path, monkeypatch):
    import joblib

    two = {"features": {"names": ["pca", "pca4"],
                        "variants": {"pca4": {"plugin": "pca", "n_components": 4}}},
           "selectors": {"names": ["viterbi"]}}
    local = run_compare(small_cfg(small_corpus_path, **two), jobs=1, **QUIET)

    def no_local_fits(*a, **k):
        raise AssertionError("the fits ran in the client, not on the cluster")

    monkeypatch.setattr(joblib, "Parallel", no_local_fits)  # fit_spaces' local path
    ex = Executor(client=client)
    res = run_compare(small_cfg(small_corpus_path, **two), executor=ex, **QUIET)
    assert res["features"]["pca4"]["dim"] == local["features"]["pca4"]["dim"]
    assert scores(res) == scores(local)
    ex.close()


class KillOnce(distributed.WorkerPlugin):
    """Kills its worker process (SIGKILL) as it starts a selection, once over the whole
    cluster: the first worker to create the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def transition(self, key, start, finish, **kw):
        import os
        import signal

        if finish != "executing" or not str(key).startswith("selecting"):
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.slow
def test_a_worker_killed_mid_run_loses_nothing(client, small_corpus_path, local_results,
                                               tmp_path):
    marker = tmp_path / "killed"
    client.register_plugin(KillOnce(marker), name="kill-once")
    try:
        res = run_compare(small_cfg(small_corpus_path), executor=Executor(client=client),
                          **QUIET)
    finally:
        client.unregister_worker_plugin("kill-once")
    assert marker.exists()  # a worker did die while it ran a selection
    assert all(c["status"] == "ok" for c in res["combinations"].values())
    assert scores(res) == scores(local_results)


@pytest.mark.slow
def test_a_task_that_loses_its_worker_on_every_try_is_recorded_failed(client):
    def die_on_zero(x):  # pickled by value: the workers need not import this module
        import os
        import signal

        if x == 0:
            os.kill(os.getpid(), signal.SIGKILL)
        return x * x

    # one try per task (the scheduler's default is 4): the test needs fewer restarts
    before = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
    client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler,
                                                           "allowed_failures", 0))
    ex = Executor(client=client)
    try:
        got = ex.map(die_on_zero, [(x,) for x in range(5)], failed=lambda e: ("failed", e),
                     desc="dying")
    finally:
        client.run_on_scheduler(lambda dask_scheduler, n=before: setattr(
            dask_scheduler, "allowed_failures", n))
    # task 0 kills every worker it runs on (others it shared a dying worker with ran again,
    # alone, and finished)
    assert got[1:] == [1, 4, 9, 16]
    assert got[0][0] == "failed" and got[0][1].startswith("KilledWorker: every try")
    # and a task that raises on every try is recorded the same way, the rest finish
    ex = Executor(client=client, retries=2)
    got = ex.map(divmod, [(7, 2), (1, 0)], failed=lambda e: ("failed", e))
    assert got == [(3, 1), ("failed", "ZeroDivisionError: integer division or modulo by zero")]


@pytest.mark.slow
def test_train_on_a_local_cluster_equals_the_local_run(client, small_corpus_path, tmp_path):
    cfg = load_config(overrides={
        "corpus": {"db": str(small_corpus_path)}, "split": {"test_fraction": 0.25},
        "metrics": {"bootstrap": 100},
        "train": {"grid_points": 3, "refine_evals": 1, "folds": 2, "max_targets": 4,
                  "ratio_min": 0.1, "ratio_max": 10.0}})
    here = run_train(cfg, "pca", "greedy", tmp_path / "local", jobs=1, **QUIET)
    there = run_train(cfg, "pca", "greedy", tmp_path / "cluster",
                      executor=Executor(client=client), **QUIET)
    assert there["trained_params"] == here["trained_params"]
    assert [e["lip_per_sequence"] for e in there["evaluations"]] == \
        [e["lip_per_sequence"] for e in here["evaluations"]]
    assert there["cv"] == here["cv"]
    strip = {k: {s: {m: v for m, v in d.items() if m not in TIMINGS} for s, d in per.items()}
             for k, per in here["test"]["per_sequence"].items()}
    assert {k: {s: {m: v for m, v in d.items() if m not in TIMINGS} for s, d in per.items()}
            for k, per in there["test"]["per_sequence"].items()} == strip


@pytest.mark.slow
def test_compare_command_runs_on_a_scheduler(client, tmp_path, small_corpus_path,
                                             local_results, capsys):
    address = client.scheduler.address
    assert address.startswith("tcp://127.0.0.1:")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[report]\nvideos = 0\n[metrics]\nbootstrap = 100\nscatter_samples = 200\n'
                   'strip_frames = 8\n[split]\ntest_fraction = 0.25\n'
                   f'[run]\nscheduler = "{address}"\n')
    out = tmp_path / "rep"
    rc = main(["compare", "--config", str(cfg), "--db", str(small_corpus_path), "--features",
               "pca", "--selectors", "greedy,viterbi", "--out", str(out)])
    assert rc == 0
    # (a worker killed by an earlier test may still be restarting)
    assert re.search(rf"cluster: scheduler {address}, [12] workers", capsys.readouterr().out)
    res = load_results(out / "results.json")
    assert res["config"]["run"]["scheduler"] == address
    assert_scores_as_local(res, local_results)


# --------------------------------------------------------------------------------------
# settings (no cluster)
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("address", ["127.0.0.1:8786", "http://host:8786", "tcp://host",
                                     "tcp://host:0", "tcp://host:99999", "tcp://a b:1", ""])
def test_a_malformed_scheduler_address_is_a_one_line_error(address):
    with pytest.raises(ConfigError, match="tcp://HOST:PORT or tls://HOST:PORT") as e:
        check_address(address) if not address else make_executor({"scheduler": address})
    assert "\n" not in str(e.value)


def test_good_addresses_pass():
    for a in ("tcp://127.0.0.1:8786", "tls://node-3.cluster:8786", "tcp://[::1]:8786"):
        assert check_address(a) == a


@pytest.mark.parametrize("cluster", ["local", "local:0", "local:two", "remote:2", "4"])
def test_a_bad_local_cluster_is_a_one_line_error(cluster):
    with pytest.raises(ConfigError, match="local:N") as e:
        make_executor({"cluster": cluster})
    assert "\n" not in str(e.value)


def test_scheduler_and_cluster_together_are_refused():
    with pytest.raises(ConfigError, match="both set"):
        make_executor({"scheduler": "tcp://127.0.0.1:8786", "cluster": "local:2"})


def test_tls_needs_certificates_and_names_a_missing_file(tmp_path, monkeypatch):
    import dask

    with dask.config.set({"distributed.comm.tls.ca-file": None,
                          "distributed.comm.tls.client.cert": None}):
        with pytest.raises(ConfigError, match="run.tls_ca_file .*distributed.comm.tls.ca-file"):
            tls_security()
        with pytest.raises(ConfigError, match="no such file") as e:
            tls_security(str(tmp_path / "ca.pem"), str(tmp_path / "cert.pem"))
        assert "ca.pem" in str(e.value)
    # dask's own configuration is where unset files come from
    sec = distributed.Security.temporary()
    ca = tmp_path / "ca.pem"
    ca.write_text(sec.tls_ca_file)
    cert = tmp_path / "cert.pem"
    cert.write_text(sec.tls_client_cert + sec.tls_client_key)
    with dask.config.set({"distributed.comm.tls.ca-file": str(ca),
                          "distributed.comm.tls.client.cert": str(cert)}):
        got = tls_security()
    assert got.require_encryption and got.tls_ca_file == str(ca)
    assert got.tls_client_cert == str(cert)


def test_an_unreachable_scheduler_is_a_one_line_error(monkeypatch):
    import toolkit.evaluation.executor as executor

    monkeypatch.setattr(executor, "CONNECT_TIMEOUT", 2)
    with pytest.raises(ToolkitError, match="cannot reach the Dask scheduler tcp://127.0.0.1:9") \
            as e:
        make_executor({"scheduler": "tcp://127.0.0.1:9"})
    assert "\n" not in str(e.value)


def test_an_unencrypted_remote_scheduler_is_warned_about(monkeypatch):
    import toolkit.evaluation.executor as executor

    monkeypatch.setattr(executor, "CONNECT_TIMEOUT", 1)
    with pytest.warns(UserWarning, match="trusted network"), pytest.raises(ToolkitError):
        make_executor({"scheduler": "tcp://192.0.2.1:8786"})  # TEST-NET-1: never routed


def test_the_local_executor_runs_in_order_and_records_failures():
    import operator

    for jobs in (1, 2):
        ex = Executor(jobs)
        assert ex.share(x := [1, 2]) is x
        got = ex.map(operator.truediv, [(1, 2), (1, 0), (3, 1)],
                     failed=lambda e: ("failed", e))
        assert got[0] == 0.5 and got[2] == 3.0
        assert got[1] == ("failed", "ZeroDivisionError: division by zero")
        with pytest.raises(ToolkitError, match="ZeroDivisionError"):
            ex.map(operator.truediv, [(1, 0)])


def test_the_config_takes_the_cluster_settings_and_a_list_of_databases(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[corpus]\ndb = ["a.h5", "b.h5"]\n[run]\nscheduler = "tls://h:1"\n'
                 'tls_ca_file = "ca.pem"\n')
    cfg = load_config(p)
    assert cfg["corpus"]["db"] == ["a.h5", "b.h5"]
    assert cfg["run"]["scheduler"] == "tls://h:1" and cfg["run"]["cluster"] == ""
    for bad in ("[]", "[1, 2]", '["a.h5", ""]'):
        p.write_text(f"[corpus]\ndb = {bad}\n")
        with pytest.raises(ConfigError, match="corpus.db"):
            load_config(p)
    p.write_text("[run]\ncluster = 2\n")
    with pytest.raises(ConfigError, match="run.cluster"):
        load_config(p)
