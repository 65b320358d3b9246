"""Campaigns (issue 18): the exact merge of survey contributions, dask, the cache, the CLI.

Two small simulated surveys of the demo area: the demo (tacks at 30 deg) and a copy with
tacks at 120 deg and another seed, so the two cross over the same field.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vgrav.factors.state import L, Q
from vgrav.pipeline.campaign.contribution import contribution_from_solve
from vgrav.pipeline.campaign.merge import covered_nodes, field_map, merge, survey_alone
from vgrav.pipeline.cli import main
from vgrav.pipeline.config import load_run_config
from vgrav.pipeline.joint.field_block import schur_complement
from vgrav.pipeline.joint.field_products import line_keyframes_xy
from vgrav.pipeline.joint.inputs import survey_extent
from vgrav.pipeline.joint.layout import shared_layout
from vgrav.pipeline.joint.method import JointHooks, run_joint, solve_joint
from vgrav.pipeline.preprocess.prepare import prepare
from vgrav.surveys.reader import load_survey
from vgrav.surveys.simulate import simulate

SCALE = 0.2
COMPONENTS = ("dg", "xi", "eta")


@pytest.fixture(scope="module")
def surveys(tmp_path_factory):
    from importlib.resources import files

    root = tmp_path_factory.mktemp("campaign")
    text = (files("vgrav.surveys") / "scenarios" / "demo.toml").read_text(encoding="utf-8")
    cross = root / "cross.toml"
    cross.write_text(text.replace("tack_heading = 30.0", "tack_heading = 120.0"),
                     encoding="utf-8")
    simulate("demo", root / "A", duration_scale=SCALE)
    simulate(str(cross), root / "B", duration_scale=SCALE, seed=7)
    return root


def _load(folder, config):
    survey = load_survey(folder)
    return survey, prepare(survey, config.preprocess)


def _line_xy(prep, js):
    return line_keyframes_xy(prep, js.info)


def test_schur_complement_matches_dense():
    rng = np.random.default_rng(3)
    from vgrav.pipeline.joint.linear_system import ColumnLayout, LinearSystem

    jac = sp.random(40, 12, density=0.4, random_state=4) + sp.eye(40, 12)
    coo = jac.tocoo()
    layout = ColumnLayout(keys=np.arange(12, dtype=np.uint64), dims=np.ones(12, np.int64),
                          offsets=np.arange(12))
    b = rng.normal(size=40)
    system = LinearSystem(layout=layout, rows=coo.row, cols=coo.col, vals=coo.data, b=b)
    keep = np.array([9, 2, 5])
    h_s, g_s = schur_complement(system, keep, rng.permutation(12))
    h = (jac.T @ jac).toarray()
    g = jac.T @ b
    rest = np.setdiff1d(np.arange(12), keep)
    sol = np.linalg.solve(h[np.ix_(rest, rest)], np.column_stack([h[np.ix_(rest, keep)],
                                                                   g[rest]]))
    ref_h = h[np.ix_(keep, keep)] - h[np.ix_(keep, rest)] @ sol[:, :3]
    ref_g = g[keep] - h[np.ix_(keep, rest)] @ sol[:, 3]
    assert np.allclose(h_s, ref_h, rtol=1e-10, atol=1e-10)
    assert np.allclose(g_s, ref_g, rtol=1e-10, atol=1e-10)


def test_one_survey_equals_run(surveys):
    """(a) A campaign of one survey gives run_joint's map to solver tolerance."""
    config = load_run_config(None)
    survey, prep = _load(surveys / "A", config)
    sol = run_joint(prep, survey, config)
    layout = shared_layout([survey_extent(prep, survey)], config.field, margin=config.map.margin,
                           ellipsoid=prep.ellipsoid)
    js = solve_joint(prep, survey, config, hooks=JointHooks(layout=layout))
    xy = _line_xy(prep, js)
    contrib = contribution_from_solve(js, name="A", key="", line_xy=xy)
    merged = merge([contrib], layout, config.field)
    assert np.array_equal(merged.prior_sigma, contrib.prior_sigma)
    product, _ = field_map(layout, config.field, merged.statistics, merged.theta, merged.cov,
                           covered_nodes(layout.grid, [xy]),
                           constrained_fraction=config.map.constrained_fraction)
    ref = sol.map_product
    assert product.grid == ref.grid
    assert np.array_equal(product.constrained, ref.constrained)
    # the merge takes the Newton step the converged solve left (|g_S|): below 0.01 mGal
    for comp in COMPONENTS:
        scale = 1.0 if comp == "dg" else 4.75  # mGal per arcsec
        assert np.max(np.abs(getattr(product, comp) - getattr(ref, comp))) * scale < 0.01
        sig, ref_sig = getattr(product, f"{comp}_sigma"), getattr(ref, f"{comp}_sigma")
        assert np.max(np.abs(sig / ref_sig - 1.0)) < 1e-4


@pytest.fixture(scope="module")
def pair(surveys):
    """Both surveys solved on the layout over their union, with their contributions."""
    config = load_run_config(None)
    loaded = [_load(surveys / n, config) for n in ("A", "B")]
    layout = shared_layout([survey_extent(p, s) for s, p in loaded], config.field,
                           margin=config.map.margin, ellipsoid=loaded[0][1].ellipsoid)
    out = []
    for name, (survey, prep) in zip(("A", "B"), loaded, strict=True):
        js = solve_joint(prep, survey, config, hooks=JointHooks(layout=layout))
        out.append((js, contribution_from_solve(js, name=name, key="",
                                                line_xy=_line_xy(prep, js))))
    return config, layout, out


def test_merge_equals_union_system(pair):
    """(b) The merge equals one solve of the union of both linearised graphs (their own
    variables kept, the field shared, one prior), built here as one sparse system."""
    config, layout, solved = pair
    merged = merge([c for _, c in solved], layout, config.field)
    n_theta = merged.theta.size
    p = 1.0 / merged.prior_sigma**2
    blocks_h, blocks_g, sizes = [], [], []
    theta_h = np.diag(p)
    theta_g = np.zeros(n_theta)
    for js, _ in solved:
        system = js.result.linearize(js.graph.builtin)
        h, g = system.normal_equations()
        h = h.tocsr()
        t = system.layout.columns([int(Q(0)), int(L(0))])
        rest = np.setdiff1d(np.arange(system.layout.n), t)
        est = js.graph.to_estimate(js.result.values)
        theta_hat = np.r_[est.sources, est.level]
        fs = js.inputs.field_setup
        p_own = 1.0 / np.r_[fs.source_sigma, fs.config.level_prior_sigma()] ** 2
        # quadratic model at this survey's solution, in the absolute field: its own prior out
        h_tt = h[t][:, t].toarray() - np.diag(p_own)
        h_nt = h[rest][:, t]
        blocks_h.append((h[rest][:, rest], h_nt))
        blocks_g.append(g[rest] + h_nt @ theta_hat)
        theta_h += h_tt
        theta_g += g[t] + p_own * theta_hat + h_tt @ theta_hat
        sizes.append(rest.size)
    n = sum(sizes)
    big_nn = sp.block_diag([b[0] for b in blocks_h])
    big_nt = sp.vstack([b[1] for b in blocks_h])
    union = sp.bmat([[big_nn, big_nt], [big_nt.T, sp.csr_matrix(theta_h)]]).tocsc()
    rhs = np.r_[np.concatenate(blocks_g), theta_g]
    s = 1.0 / np.sqrt(union.diagonal())
    scaled = sp.diags(s) @ union @ sp.diags(s)
    lu = spla.splu(scaled.tocsc())
    x = s * lu.solve(s * rhs)
    e = np.zeros((n + n_theta, n_theta))
    e[n + np.arange(n_theta), np.arange(n_theta)] = 1.0
    cov = (s[:, None] * lu.solve(s[:, None] * e))[n:]
    theta_union = x[n:]
    n_src = layout.layer.n
    # sources and level in mGal: agreement far below any sigma
    assert np.max(np.abs(merged.theta - theta_union)) < 1e-6 * np.max(np.abs(theta_union[:n_src]))
    sig_m, sig_u = np.sqrt(np.diag(merged.cov)), np.sqrt(np.diag(cov))
    assert np.max(np.abs(sig_m / sig_u - 1.0)) < 1e-6


def test_merged_sigma_below_each_survey(pair):
    """(c) Where the surveys overlap the merged map's sigma is below each survey's alone."""
    config, layout, solved = pair
    contribs = [c for _, c in solved]
    merged = merge(contribs, layout, config.field)
    frac = config.map.constrained_fraction
    covers = [covered_nodes(layout.grid, [c.line_xy]) for c in contribs]
    both = covers[0] & covers[1]
    assert both.sum() >= 4
    merged_map, _ = field_map(layout, config.field, merged.statistics, merged.theta, merged.cov,
                              covers[0] | covers[1], constrained_fraction=frac)
    for c, cov_nodes in zip(contribs, covers, strict=True):
        theta, cov = survey_alone(c, merged.prior_sigma)
        alone, _ = field_map(layout, config.field, merged.statistics, theta, cov, cov_nodes,
                             constrained_fraction=frac)
        m = both.reshape(alone.dg.shape)
        for comp in COMPONENTS:
            sm, sa = getattr(merged_map, f"{comp}_sigma")[m], getattr(alone, f"{comp}_sigma")[m]
            assert np.all(sm <= sa * (1 + 1e-9)), comp
        assert np.median(merged_map.dg_sigma[m] / alone.dg_sigma[m]) < 0.95


def _write_campaign(folder, members, layout: bool, tolerance: float | None = None):
    text = f'name = "demo-pair"\nmembers = {json.dumps(members)}\n'
    if tolerance is not None:
        text += f"update_tolerance = {tolerance}\n"
    if layout:
        # the demo area in UTM 37N, wide enough for both surveys
        text += ('[layout]\ncrs = "EPSG:32637"\nbounds = [411900.0, 4938300.0, 413500.0, '
                 '4939900.0]\nspacing = 100.0\nreference_depth = 30.0\nmax_depth = 40.0\n'
                 'sea_surface_height = 0.0\nellipsoid = "PZ-90.11"\n')
    (folder / "campaign.toml").write_text(text, encoding="utf-8")


def test_cli_rerun_solves_only_the_new_survey(surveys, tmp_path):
    """A LocalCluster started here (--scheduler); the second run, with a survey added to a
    fixed layout, solves only that survey."""
    from distributed import LocalCluster

    camp = tmp_path / "camp"
    camp.mkdir()
    out = tmp_path / "out"
    _write_campaign(camp, [str(surveys / "A")], layout=True)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=None) as cluster:
        assert main(["campaign", str(camp), "--out", str(out), "--scheduler",
                     cluster.scheduler_address, "-q"]) == 0
        first = json.loads((out / "products" / "summary.json").read_text())
        assert first["solved"] == ["A"] and first["reused"] == []
        saved = out / "surveys" / "A" / "contribution.npz"
        stamp = saved.stat().st_mtime_ns
        both = [str(surveys / "A"), str(surveys / "B")]

        def rerun(tolerance):
            _write_campaign(camp, both, layout=True, tolerance=tolerance)
            assert main(["campaign", str(camp), "--out", str(out), "--scheduler",
                         cluster.scheduler_address, "-q"]) == 0
            return json.loads((out / "products" / "summary.json").read_text())

        # B added; a tolerance nothing reaches keeps A's back-substitution of A alone
        loose = rerun(1e9)
        # B changes A's map by sigmas: with no tolerance A is back-substituted again
        summary = rerun(0.0)
        # nothing changed: nothing solved, not even a back-substitution
        third = rerun(None)
    assert loose["solved"] == ["B"] and loose["reused"] == ["A"]
    assert saved.stat().st_mtime_ns == stamp
    assert loose["back_substitution"]["updated"] == ["B"]
    assert loose["back_substitution"]["kept"]["A"] > 0.5  # B moved A's map by sigmas
    assert summary["solved"] == [] and summary["back_substitution"]["updated"] == ["A"]
    assert set(summary["surveys"]) == {"A", "B"}
    for name in ("map.tif", "map.nc", "map.csv"):
        assert (out / "products" / name).is_file()
    rel = summary["surveys"]["B"]["relative_to_campaign"]["dg"]
    assert rel["sigma_ratio_median"] < 1.0
    assert third["solved"] == [] and third["back_substitution"]["updated"] == []
    assert third["back_substitution"]["kept"] == {"A": 0.0, "B": 0.0}
    _check_back_substitution(out, ["A", "B"], third)
    _check_report(out, third)


def _check_report(out, summary):
    """The campaign report: crossovers between the two surveys, raw and adjusted, and each
    survey's offset against the other (equal and opposite for a pair)."""
    import pandas as pd

    products = out / "products"
    assert (products / "report.html").is_file()
    table = pd.read_csv(products / "crossovers.csv")
    between = table[table["survey_a"] != table["survey_b"]]
    assert set(between["stage"]) == {"raw", "adjusted"} and len(between) >= 2
    block = summary["crossovers"]
    assert block["n_between"] == len(between) // 2
    off = {(r["survey"], r["stage"]): r for r in block["survey_offsets"]}
    for stage in ("raw", "adjusted"):
        assert off[("A", stage)]["dg_mean"] == pytest.approx(-off[("B", stage)]["dg_mean"])
    # the merge brings the surveys' line values together at their crossings
    rms = {st: float(np.sqrt(np.mean(between.loc[between["stage"] == st, "coe_dg"] ** 2)))
           for st in ("raw", "adjusted")}
    assert rms["adjusted"] < rms["raw"], rms
    html = (products / "report.html").read_text(encoding="utf-8")
    assert "between surveys" in html and "Each survey against the others" in html


def test_pair_statistics_signs():
    """A pair's mean is survey_a minus survey_b whichever order the crossing lists them."""
    import pandas as pd

    from vgrav.reports.campaign import pair_statistics, survey_offsets

    table = pd.DataFrame({"stage": ["raw"] * 3, "survey_a": ["A", "B", "A"],
                          "survey_b": ["B", "A", "A"], "coe_dg": [1.0, -3.0, 0.5],
                          "coe_xi": [0.0] * 3, "coe_eta": [0.0] * 3})
    pairs = pair_statistics(table).set_index(["survey_a", "survey_b"])
    assert pairs.loc[("A", "B"), "dg_mean"] == pytest.approx(2.0)
    assert pairs.loc[("A", "B"), "n"] == 2 and pairs.loc[("A", "A"), "kind"] == "within"
    off = survey_offsets(table, ["A", "B"]).set_index("survey")
    assert off.loc["A", "dg_mean"] == pytest.approx(2.0)
    assert off.loc["B", "dg_mean"] == pytest.approx(-2.0)


def test_campaign_statistics_from_the_evidence_of_all_surveys():
    """The campaign's source sigmas maximise the evidence of all the surveys' data: from many
    weak surveys of a field drawn with known layer sigmas they come out near the truth, where
    each survey's own fit is pulled to the weak prior's centre (the configuration's 10 mGal)
    and so is the geometric mean of those fits."""
    from vgrav.pipeline.campaign.contribution import Contribution
    from vgrav.pipeline.campaign.merge import campaign_statistics
    from vgrav.pipeline.joint.field_setup import FieldConfig
    from vgrav.pipeline.joint.marginal_likelihood import fit_by_evidence

    rng = np.random.default_rng(11)
    layer = np.r_[np.zeros(60, int), np.ones(20, int)]
    true_sigma = np.array([0.3, 2.0])
    n = layer.size + 8
    q = np.r_[rng.normal(size=layer.size) * true_sigma[layer], np.zeros(8)]
    config = FieldConfig()
    contribs, own = [], []
    for k in range(12):
        # each survey sees 15 random mixtures of the sources with 0.1 mGal noise
        a = np.zeros((15, n))
        a[:, :layer.size] = rng.normal(size=(15, layer.size)) / np.sqrt(layer.size)
        y = a @ q + rng.normal(scale=0.1, size=15)
        info, eta = a.T @ a / 0.01, a.T @ y / 0.01
        fit = fit_by_evidence(info, eta, layer, np.asarray(config.level_sigma, float),
                              (1.0, 1.0, 1.0), centre=(*config.source_sigma, 1.0),
                              fit_gradient=False)
        own.append(fit.source_sigma)
        contribs.append(Contribution(
            name=f"s{k}", key="", info=info, eta=eta, theta=np.zeros(n),
            prior_sigma=np.ones(n), gradient=np.zeros(n), line_xy=np.zeros((0, 2)),
            statistics={"source_sigma": list(fit.source_sigma), "residual_sigma": 0.1,
                        "gradient_sigma": 1.0, "water": 0.0,
                        "log_sigma_covariance": (np.eye(4) * 0.5).tolist()}, meta={}))
    stats = campaign_statistics(contribs, config, layer)
    assert stats["method"] == "campaign evidence"
    merged = np.array(stats["source_sigma"])
    gmean = np.exp(np.mean(np.log(own), axis=0))
    assert np.all(np.abs(np.log(merged / true_sigma)) < np.log(1.5)), merged
    assert np.all(np.abs(np.log(merged / true_sigma)) < np.abs(np.log(gmean / true_sigma))), \
        (merged, gmean)
    # the layers' log-sigma covariance is the campaign evidence's, sharper than one survey's
    cov = np.asarray(stats["log_sigma_covariance"])
    assert np.all(np.diag(cov)[:2] < 0.5 / 12) and np.allclose(cov[:2, 2:], 0.0)
    # one survey: its own statistics, as vgrav run fitted them
    assert campaign_statistics(contribs[:1], config, layer)["source_sigma"] == \
        contribs[0].statistics["source_sigma"]


def _check_back_substitution(out, members, summary):
    """Each survey's back-substituted products hold the merged map: its own solve with the
    other survey's information gives the campaign's field (to the second merge's step)."""
    import pandas as pd

    merged = pd.read_csv(out / "products" / "map.csv", comment="#")
    step = summary["back_substitution"]["iterations"][-1]
    assert step["max_change_sigma"] < 0.25, step
    for name in members:
        products = out / "surveys" / name / "products"
        own = json.loads((products / "summary.json").read_text())
        assert own["campaign"]["member"] == name
        assert own["field_model"]["statistics_fitted"] is False
        track = pd.read_csv(products / "track.csv", comment="#")
        assert {"dg", "dg_line", "lat", "lon"} <= set(track.columns)
        mine = pd.read_csv(products / "map.csv", comment="#")
        both = merged.merge(mine, on=["x", "y"], suffixes=("", "_own"))
        assert len(both) >= 0.9 * len(merged)
        for comp, tol in (("dg", 0.1), ("xi", 0.02), ("eta", 0.02)):
            diff = np.abs(both[comp] - both[f"{comp}_own"])
            sig = both[f"{comp}_sigma"]
            assert np.max(diff / sig) < 0.25, (name, comp, float(np.max(diff)))
            assert np.max(diff) < tol * max(1.0, float(np.max(np.abs(both[comp])))), comp
            ratio = both[f"{comp}_sigma_own"] / sig
            assert np.all(np.abs(ratio - 1.0) < 0.1), (name, comp, float(ratio.min()),
                                                        float(ratio.max()))


def test_cli_survey_folders_default_cluster(surveys, tmp_path):
    out = tmp_path / "out"
    assert main(["campaign", str(surveys / "A"), str(surveys / "B"), "--out", str(out),
                 "-q", "--no-tracks"]) == 0
    summary = json.loads((out / "products" / "summary.json").read_text())
    assert summary["solved"] == ["A", "B"]
    assert summary["layout"]["fixed"] is False
    assert summary["back_substitution"] == {"done": False, "updated": [], "kept": {},
                                            "update_tolerance_sigma": 0.1, "products": {},
                                            "iterations": []}
    assert not (out / "surveys" / "A" / "products").exists()


@pytest.mark.parametrize(("text", "needle"), [
    ('members = ["A"]\n', "name = None"),
    ('name = "x"\nmembers = []\n', "members = []"),
    ('name = "x"\nmembers = ["nope"]\n', "'nope': not a survey folder"),
    ('name = "x"\nmembers = ["A"]\ncolour = 1\n', "unknown key(s) colour"),
    ('name = "x"\nmembers = ["A"]\n[layout]\ncrs = 32637\n', "[layout] missing key(s)"),
    ('name = "x"\nmembers = ["A"]\nreference_depth = "deep"\n', "reference_depth = 'deep'"),
    ('name = "x"\nmembers = ["A"]\nupdate_tolerance = -1\n', "update_tolerance = -1.0"),
    ('name = "x"\nmembers = ["A"]\nmax_merge_rounds = 0\n', "max_merge_rounds = 0"),
    ('name = "x"\nmembers = ["A"]\nmerge_tolerance = "a"\n', "merge_tolerance = 'a'"),
    ('name = "x"\nmembers = [\n', "TOML syntax error"),
    ("#" * (2**20 + 1) + "\n", "larger than the limit"),  # bounded read, as survey.toml
])
def test_bad_campaign_toml_exit_2(surveys, tmp_path, capsys, text, needle):
    camp = tmp_path / "camp"
    camp.mkdir()
    (camp / "A").symlink_to(surveys / "A")
    (camp / "campaign.toml").write_text(text, encoding="utf-8")
    assert main(["campaign", str(camp), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "campaign.toml" in err and "Traceback" not in err


def test_not_a_survey_folder_exit_2(tmp_path, capsys):
    assert main(["campaign", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "neither a campaign folder" in capsys.readouterr().err


def test_bad_scheduler_exit_2(surveys, tmp_path, capsys):
    assert main(["campaign", str(surveys / "A"), "--out", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:9", "-q"]) == 2
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in capsys.readouterr().err


def test_bad_member_exit_2_names_it(surveys, tmp_path, capfd):
    """A member with a bad cell: exit 2, one line naming the member, its folder and the cell,
    no traceback (not even the workers'), no products."""
    import shutil

    bad = tmp_path / "B"
    shutil.copytree(surveys / "B", bad)
    lines = (bad / "depth.csv").read_text(encoding="utf-8").splitlines()
    t = lines[4].split(",")[0]
    lines[4] = f"{t},abc"
    (bad / "depth.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["campaign", str(surveys / "A"), str(bad), "--out", str(out), "-q"]) == 2
    captured = capfd.readouterr()  # the file descriptors: the worker processes' output too
    err = captured.err + captured.out
    assert "campaign member B" in err and "depth.csv row 4" in err and "'abc'" in err
    assert "Traceback" not in err and "Compute Failed" not in err
    assert not (out / "products").exists()


def test_iterated_merge_converges(surveys, tmp_path):
    """Back-substitution and merge repeated (tolerances 0, two rounds): each round is a
    Gauss-Newton step of the whole campaign, the second moves the field far less than the
    first."""
    camp = tmp_path / "camp"
    camp.mkdir()
    (camp / "campaign.toml").write_text(
        f'name = "iter"\nmembers = {json.dumps([str(surveys / "A"), str(surveys / "B")])}\n'
        "merge_tolerance = 0.0\nupdate_tolerance = 0.0\nmax_merge_rounds = 2\n",
        encoding="utf-8")
    out = tmp_path / "out"
    assert main(["campaign", str(camp), "--out", str(out), "-q", "--no-report"]) == 0
    steps = json.loads((out / "products" / "summary.json").read_text())[
        "back_substitution"]["iterations"]
    assert [s["merge"] for s in steps] == [1, 2, 3]
    first, second = steps[1]["max_change_sigma"], steps[2]["max_change_sigma"]
    assert first < 0.5 and second < 0.2 * first, (first, second)
