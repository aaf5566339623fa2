"""Clusters this process starts: `--cluster local:N` from the command line, and TLS with
temporary certificates (each a LocalCluster of worker processes bound to 127.0.0.1,
dashboard off)."""

from __future__ import annotations

import pytest

from toolkit.cli import main
from toolkit.errors import ConfigError
from toolkit.evaluation.executor import make_executor
from toolkit.evaluation.results import load_results

distributed = pytest.importorskip("distributed")

from tests.test_cluster import assert_scores_as_local  # noqa: E402 - needs distributed

SMALL = ('[report]\nvideos = 0\n[metrics]\nbootstrap = 100\nscatter_samples = 200\n'
         'strip_frames = 8\n[split]\ntest_fraction = 0.25\n')


@pytest.fixture(scope="module")
def local_results(small_corpus_path):
    from tests.test_cluster import small_cfg
    from toolkit.evaluation.compare import run_compare

    return run_compare(small_cfg(small_corpus_path), jobs=1, log=lambda *a: None)


def local_cluster(n=2, **kw):
    return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                    host="127.0.0.1", dashboard_address=None, **kw)


@pytest.mark.slow
def test_compare_command_starts_a_local_cluster(tmp_path, small_corpus_path, local_results,
                                                capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    out = tmp_path / "rep"
    rc = main(["compare", "--config", str(cfg), "--db", str(small_corpus_path), "--features",
               "pca", "--selectors", "greedy,viterbi", "--cluster", "local:2", "--out",
               str(out)])
    assert rc == 0
    assert "LocalCluster of 2 worker processes at tcp://127.0.0.1:" in capsys.readouterr().out
    res = load_results(out / "results.json")
    assert res["config"]["run"]["cluster"] == "local:2"
    assert_scores_as_local(res, local_results)


# --------------------------------------------------------------------------------------
# TLS
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_compare_over_tls_with_temporary_certificates(tmp_path, small_corpus_path,
                                                      local_results):
    sec = distributed.Security.temporary()
    files = {}
    for name, pem in (("ca", sec.tls_ca_file), ("cert", sec.tls_client_cert),
                      ("key", sec.tls_client_key)):
        files[name] = tmp_path / f"{name}.pem"
        files[name].write_text(pem)
    conf = tmp_path / "c.toml"
    conf.write_text(SMALL + f'[run]\ntls_ca_file = "{files["ca"]}"\ntls_cert = "{files["cert"]}"\n'
                    f'tls_key = "{files["key"]}"\n')
    with local_cluster(security=sec, protocol="tls") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        # without certificates a client is refused a connection (no silent plain text)
        with pytest.raises(ConfigError, match="tls://"):
            make_executor({"scheduler": address})
        out = tmp_path / "rep"
        rc = main(["compare", "--config", str(conf), "--db", str(small_corpus_path),
                   "--features", "pca", "--selectors", "greedy,viterbi", "--scheduler",
                   address, "--out", str(out)])
        assert rc == 0
    res = load_results(out / "results.json")
    assert res["config"]["run"]["scheduler"] == address
    assert {k: sorted(c["sequences"]) for k, c in res["combinations"].items()} == \
        {k: sorted(c["sequences"]) for k, c in local_results["combinations"].items()}
    assert all(c["status"] == "ok" for c in res["combinations"].values())
