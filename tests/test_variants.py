"""Named variants and sweeps: naming, checking, expansion, one fit per identity, the runs."""

from __future__ import annotations

import pytest

from tests.test_harness import assert_two_combinations_not_different
from toolkit.cli import main
from toolkit.commands.compare import parse_sweep
from toolkit.config import load_config
from toolkit.errors import ConfigError, PluginError
from toolkit.evaluation.compare import run_compare
from toolkit.evaluation.variants import plan_comparison, sweep_points
from toolkit.report.compare import summary_rows


def cfg_of(db_path=None, **sections):
    ov = {"metrics": {"bootstrap": 200, "scatter_samples": 300, "strip_frames": 8},
          "split": {"test_fraction": 0.25}, "selectors": {"names": ["greedy"]}}
    if db_path is not None:
        ov["corpus"] = {"db": str(db_path)}
    for k, v in sections.items():
        ov.setdefault(k, {}).update(v)
    return load_config(overrides=ov)


def quiet(*a):
    pass


# --------------------------------------------------------------------------------------
# checking


def test_a_variant_names_its_plugin_in_the_config(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[features.variants.lle_k10]\nn_neighbors = 10\n')
    with pytest.raises(ConfigError, match=r"c.toml: \[features.variants.lle_k10\] needs plugin"):
        load_config(p)
    p.write_text('[features.variants."lle/k10"]\nplugin = "lle"\n')
    with pytest.raises(ConfigError, match="variant name 'lle/k10'"):
        load_config(p)
    p.write_text('[features.variants.lle_k10]\nplugin = "lle"\nn_neighbors = 10\n')
    assert load_config(p)["features"]["variants"]["lle_k10"] == {"plugin": "lle",
                                                                  "n_neighbors": 10}


@pytest.mark.parametrize("table, message", [
    ({"plugin": "pca", "n_componentz": 8},
     r"\[features.variants.pca8\]: unknown parameter 'n_componentz' of feature space 'pca'; "
     r"its parameters are n_components, n_iter, random_state"),
    ({"plugin": "pca", "n_components": "8"},
     r"\[features.variants.pca8\]: n_components must be int like the default 12 of feature "
     r"space 'pca', got '8'"),
    ({"plugin": "pca", "n_components": 8.5},
     r"\[features.variants.pca8\]: n_components must be int"),
    ({"plugin": "pca", "n_components": True},
     r"\[features.variants.pca8\]: n_components must be int"),
])
def test_a_variant_parameter_is_checked_like_a_plugin_parameter(table, message):
    cfg = cfg_of(features={"names": ["pca8"], "variants": {"pca8": table}})
    with pytest.raises(ConfigError, match=message):
        plan_comparison(cfg)


def test_unknown_plugin_selector_variant_and_shadowing_names():
    cfg = cfg_of(features={"names": ["x"], "variants": {"x": {"plugin": "pcaa"}}})
    with pytest.raises(PluginError, match="unknown feature space 'pcaa'; installed: .*pca"):
        plan_comparison(cfg)
    cfg = cfg_of(features={"names": ["pca"]},
                 selectors={"names": ["b8"], "variants": {"b8": {"plugin": "beam",
                                                                 "width": "8"}}})
    with pytest.raises(ConfigError, match=r"\[selectors.variants.b8\]: width must be int"):
        plan_comparison(cfg)
    cfg = cfg_of(features={"names": ["pca"], "variants": {"pca": {"plugin": "pca"}}})
    with pytest.raises(ConfigError, match="'pca' is an installed feature space; give the "
                       "variant a name of its own"):
        plan_comparison(cfg)
    # a plain plugin's own parameters are checked the same way, naming their table
    cfg = cfg_of(features={"names": ["pca"], "params": {"pca": {"n_iter": 2.5}}})
    with pytest.raises(ConfigError, match=r"\[features.params.pca\]: n_iter must be int"):
        plan_comparison(cfg)


def test_names_and_parameters_of_a_plan():
    cfg = cfg_of(features={"names": ["pca8", "pca"], "params": {"pca": {"n_iter": 3}},
                           "variants": {"pca8": {"plugin": "pca", "n_components": 8}}},
                 selectors={"names": ["greedy", "b8"],
                            "variants": {"b8": {"plugin": "beam", "width": 8}}})
    plan = plan_comparison(cfg)
    assert list(plan.features) == ["pca8", "pca"]
    assert plan.features["pca8"].plugin == "pca"
    assert plan.features["pca8"].full_params["n_components"] == 8
    assert plan.features["pca"].params == {"n_iter": 3}
    assert list(plan.combinations) == ["pca8/greedy", "pca8/b8", "pca/greedy", "pca/b8"]
    assert plan.record()["selectors"]["b8"] == {"plugin": "beam", "params": {"width": 8},
                                               "swept": {}, "source": "variant"}
    assert plan.sweep is None and plan.costs == {"": {}}


# --------------------------------------------------------------------------------------
# sweeps


def test_sweep_points_product_and_zip():
    sw = {"mode": "product", "features.lle.n_neighbors": [8, 12], "costs.alpha_c": [0.1, 1, 10]}
    pts = sweep_points(sw)
    assert len(pts) == 6
    assert pts[0] == {"features.lle.n_neighbors": 8, "costs.alpha_c": 0.1}
    assert pts[-1] == {"features.lle.n_neighbors": 12, "costs.alpha_c": 10}
    assert len({tuple(p.values()) for p in pts}) == 6
    zipped = sweep_points({"mode": "zip", "a.b.c": [1, 2], "costs.p": [3, 4]})
    assert zipped == [{"a.b.c": 1, "costs.p": 3}, {"a.b.c": 2, "costs.p": 4}]
    with pytest.raises(ConfigError, match=r"zip.*one length, got a.b.c: 2, costs.p: 3"):
        sweep_points({"mode": "zip", "a.b.c": [1, 2], "costs.p": [3, 4, 5]})
    assert sweep_points({"mode": "product"}) == []


def test_sweep_keys_are_checked_in_the_config(tmp_path):
    with pytest.raises(ConfigError, match="sweep key 'features.n_neighbors' must be"):
        load_config(overrides={"sweep": {"features.n_neighbors": [1, 2]}})
    with pytest.raises(ConfigError, match="non-empty list"):
        load_config(overrides={"sweep": {"costs.alpha_c": 2}})
    with pytest.raises(ConfigError, match="lists a value twice"):
        load_config(overrides={"sweep": {"costs.alpha_c": [1, 1]}})
    with pytest.raises(ConfigError, match="sweep.mode' must be one of product, zip"):
        load_config(overrides={"sweep": {"mode": "grid"}})
    p = tmp_path / "s.toml"
    p.write_text('[sweep]\n"features.lle.n_neighbors" = [8, 12, 20, 40]\nmode = "zip"\n')
    assert load_config(p)["sweep"] == {"mode": "zip", "features.lle.n_neighbors": [8, 12, 20, 40]}
    cfg = cfg_of(features={"names": ["pca"]}, sweep={"costs.alpha": [1.0, 2.0]})
    with pytest.raises(ConfigError, match=r"\[sweep\] 'costs.alpha': unknown cost parameter"):
        plan_comparison(cfg)
    cfg = cfg_of(features={"names": ["pca"]}, sweep={"features.pca.n_components": ["8", "9"]})
    with pytest.raises(ConfigError, match=r"\[sweep\] features.pca.n_components = 8: "
                       "n_components must be int"):
        plan_comparison(cfg)
    cfg = cfg_of(features={"names": ["pca"]}, sweep={"costs.alpha_c": [-1.0, 1.0]})
    with pytest.raises(ConfigError, match=r"\[sweep\] alpha_c=-1: "):
        plan_comparison(cfg).cost_params(cfg["costs"])


def test_a_sweep_expands_into_named_variants_and_cost_settings():
    cfg = cfg_of(features={"names": ["lle", "pca"]},
                 sweep={"features.lle.n_neighbors": [8, 12], "features.lle.n_components": [6],
                        "costs.alpha_c": [0.5, 2.0]})
    plan = plan_comparison(cfg)
    assert list(plan.features) == ["lle[n_neighbors=8,n_components=6]", "pca",
                                   "lle[n_neighbors=12,n_components=6]"]
    v = plan.features["lle[n_neighbors=12,n_components=6]"]
    assert v.plugin == "lle" and v.params == {"n_neighbors": 12, "n_components": 6}
    assert v.swept == {"n_neighbors": 12, "n_components": 6} and v.source == "sweep"
    assert plan.costs == {"alpha_c=0.5": {"alpha_c": 0.5}, "alpha_c=2": {"alpha_c": 2.0}}
    # 2 x 2 sweep points, each lle variant and pca at each cost setting
    assert len(plan.combinations) == 6
    c = plan.combinations["lle[n_neighbors=8,n_components=6]/greedy/alpha_c=2"]
    assert c["sweep"] == {"features.lle.n_neighbors": 8, "features.lle.n_components": 6,
                          "costs.alpha_c": 2.0}
    assert plan.combinations["pca/greedy/alpha_c=0.5"]["sweep"] == {"costs.alpha_c": 0.5}
    assert plan.sweep == {"mode": "product", "points": 4, "parameters": {
        "features.lle.n_neighbors": [8, 12], "features.lle.n_components": [6],
        "costs.alpha_c": [0.5, 2.0]}}
    zipped = plan_comparison(cfg_of(features={"names": ["pca"]}, sweep={
        "mode": "zip", "features.pca.n_components": [4, 8], "costs.alpha_c": [0.5, 2.0]}))
    assert list(zipped.combinations) == ["pca[n_components=4]/greedy/alpha_c=0.5",
                                         "pca[n_components=8]/greedy/alpha_c=2"]


def test_the_sweep_flag():
    assert parse_sweep(["features.lle.n_neighbors=8,12, 20", "costs.alpha_c=0.1,1e1",
                        "costs.w_form=bounded,exponential", "costs.backward_natural=true"]) == {
        "features.lle.n_neighbors": [8, 12, 20], "costs.alpha_c": [0.1, 10.0],
        "costs.w_form": ["bounded", "exponential"], "costs.backward_natural": [True]}
    for bad in ("features.lle.n_neighbors", "costs.alpha_c=", "costs.alpha_c=1,,2"):
        with pytest.raises(ConfigError, match="--sweep"):
            parse_sweep([bad])
    with pytest.raises(ConfigError, match="given twice"):
        parse_sweep(["costs.p=2", "costs.p=3"])


# --------------------------------------------------------------------------------------
# runs


def test_one_plugin_under_two_names_is_fitted_once_and_not_different_on_any_metric(
        small_corpus_path):
    """Issue 13's last criterion, with variants: the same plugin twice, two names."""
    variants = {"pca_a": {"plugin": "pca", "n_components": 8},
                "pca_b": {"plugin": "pca", "n_components": 8}}
    cfg = cfg_of(small_corpus_path, features={"names": ["pca_a", "pca_b"], "variants": variants},
                 split={"test_fraction": 0.5})
    lines = []
    res = run_compare(cfg, log=lines.append)
    fi = res["features"]
    assert fi["pca_a"]["same_as"] is None and fi["pca_b"]["same_as"] == "pca_a"
    assert sum("fitted once" in x for x in lines) == 1
    assert res["variants"]["features"]["pca_b"]["plugin"] == "pca"
    assert res["variants"]["features"]["pca_b"]["params"] == {"n_components": 8}
    assert set(res["combinations"]) == {"pca_a/greedy", "pca_b/greedy"}
    summ = res["summary"]
    for m in res["metrics"]:  # every metric, timings too: one selection served both names
        a, b = summ["means"]["pca_a/greedy"].get(m), summ["means"]["pca_b/greedy"].get(m)
        assert a == b
    tested = assert_two_combinations_not_different(res)
    ranked = [m for m, meta in res["metrics"].items() if meta["direction"]]
    header, rows = summary_rows(res)
    for i, m in enumerate(header[1:], start=1):
        if m in ranked and m not in tested:  # a timing: ranked, not tested, and equal
            assert len({r[i].rstrip(" *~") for r in rows}) == 1


def test_a_sweep_runs_as_one_comparison_and_a_failed_variant_is_recorded(
        tmp_path, small_corpus_path):
    # n_components = 0 passes the parameter check (an int) and fails in the fit
    cfg = cfg_of(small_corpus_path, features={"names": ["pca"]},
                 sweep={"features.pca.n_components": [0, 4, 8], "costs.alpha_c": [0.5, 2.0]})
    res = run_compare(cfg, log=quiet)
    combos = res["combinations"]
    assert len(combos) == 6
    failed = [k for k, c in combos.items() if c["status"] == "failed"]
    assert sorted(failed) == ["pca[n_components=0]/greedy/alpha_c=0.5",
                              "pca[n_components=0]/greedy/alpha_c=2"]
    assert res["features"]["pca[n_components=0]"]["ok"] is False
    ok = [k for k in combos if k not in failed]
    assert all(k in res["summary"]["means"] and res["summary"]["means"][k] for k in ok)
    assert combos["pca[n_components=4]/greedy/alpha_c=2"]["cost_params"]["alpha_c"] == 2.0
    assert res["features"]["pca[n_components=8]"]["dim"] == 10
    assert res["features"]["pca[n_components=4]"]["dim"] == 6
    sw = res["sweep"]
    assert sw["points"] == 6 and sw["combinations"][ok[0]]["costs.alpha_c"] in (0.5, 2.0)
    # different cost settings give different selections on the same space
    a = combos["pca[n_components=8]/greedy/alpha_c=0.5"]["sequences"]
    b = combos["pca[n_components=8]/greedy/alpha_c=2"]["sequences"]
    assert any(a[s]["selected"] != b[s]["selected"] for s in a)


def test_compare_sweep_from_the_command_line(tmp_path, small_corpus_path, capsys):
    out = tmp_path / "r"
    rc = main(["compare", "--db", str(small_corpus_path), "--features", "pca",
               "--selectors", "greedy", "--sweep", "features.pca.n_components=4,8",
               "--sweep", "costs.alpha_c=0.5,2", "--sweep-mode", "zip", "--out", str(out)])
    assert rc == 0
    import json

    res = json.loads((out / "results.json").read_text())
    assert sorted(res["combinations"]) == ["pca[n_components=4]/greedy/alpha_c=0.5",
                                           "pca[n_components=8]/greedy/alpha_c=2"]
    assert res["sweep"]["mode"] == "zip"
    html = (out / "report.html").read_text()
    assert "pca[n_components=4]/greedy/alpha_c=0.5" in html
    assert "<h2>Variants</h2>" in html and "Sweep (zip" in html
    for path in ("features.pca.n_components", "costs.alpha_c"):
        assert (out / "figures" / f"sweep-{path}.png").stat().st_size > 10000
        assert f'alt="sweep-{path}"' in html
    md = (out / "report.md").read_text()
    assert "| pca[n_components=8] | feature space | pca | n_components=8 | [sweep] |" in md
    assert "| alpha_c=2 | cost setting | [costs] | alpha_c=2 | [sweep] |  |" in md
    import csv

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert {(r["features"], r["costs"]) for r in rows} == {("pca[n_components=4]", "alpha_c=0.5"),
                                                          ("pca[n_components=8]", "alpha_c=2")}
