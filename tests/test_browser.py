"""What a reviewer sees of a study in MLflow's own UI, in a real headless browser.

A tiny CartPole sweep (two methods, two seeds) goes to a real `mlflow server`; Debian's Chromium,
driven by Playwright for Python, then opens the experiment, its method comparison view, a DQN
run, the auto-encoder run it links to, and the sweep parent's analysis figure. Screenshots go to
$DAQN_BROWSER_SHOTS (default: the test's temporary folder). `make browser-check` runs this alone.
"""

import os
import re
import shutil
import sys
from pathlib import Path

import mlflow
import pytest

from tests import warm
from tests.conftest import CEILING, ROOT, TINY, free_port, mlflow_server
from tests.jobs import SEQUENTIAL

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
playwright = pytest.importorskip(
    "playwright.sync_api", reason="the browser check needs Playwright for Python: pip install -e '.[test]'"
)
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(CHROMIUM is None, reason="the browser check needs Chromium: apt-get install -y chromium"),
]
LOAD_MS = 60_000  # the UI's first load on a busy 2-core machine


@pytest.fixture(scope="session")  # once per worker (tests/test_distributed.py says why)
def study(tmp_path_factory, migrated_store_file):
    """A server holding a finished two-method, two-seed sweep; its URI and the runs by name."""
    folder = tmp_path_factory.mktemp("browser")
    with mlflow_server(folder, free_port(), tables=migrated_store_file) as uri:
        command = [sys.executable, "run.py", "-m", "tracking=server", f"tracking.uri={uri}", "pretrain=none,all",
                   "seed=0,1", *TINY, "video.record=true", f"hydra.sweep.dir={folder / 'sweep'}", *SEQUENTIAL]  # fmt: skip
        out = warm.run(command, cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
        assert out.returncode == 0, out.stderr[-3000:]
        client = mlflow.MlflowClient(uri)
        experiment = client.get_experiment_by_name("daqn-cartpole")
        runs = {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}
        yield uri, experiment.experiment_id, runs


@pytest.fixture(scope="session")  # once per worker (tests/test_distributed.py says why)
def browser():
    with playwright.sync_playwright() as driver:
        chromium = driver.chromium.launch(
            executable_path=CHROMIUM,
            args=["--headless", "--no-sandbox", "--disable-background-networking", "--disable-component-update"],
        )
        yield chromium
        chromium.close()


@pytest.fixture()
def page(browser, request):
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    page = context.new_page()
    page.set_default_timeout(LOAD_MS)
    page.shots = Path(os.environ.get("DAQN_BROWSER_SHOTS") or request.config._tmp_path_factory.getbasetemp())
    page.shots.mkdir(parents=True, exist_ok=True)
    yield page
    page.screenshot(path=str(page.shots / f"{request.node.name}.png"))
    context.close()


def follow(page, link: str):
    """Click a description's link: MLflow's markdown opens links in a new tab; that tab, loaded."""
    with page.context.expect_page() as opened:
        page.get_by_role("link", name=link).first.click()
    tab = opened.value
    tab.set_default_timeout(LOAD_MS)
    return tab


def test_the_experiment_opens_on_its_runs_and_its_description_links_the_method_comparison(study, page):
    uri, experiment_id, _ = study
    page.goto(f"{uri}/#/experiments/{experiment_id}/runs?workflowType=machine_learning")
    page.get_by_text(re.compile(r"^\d+ matching runs$")).wait_for()  # the runs table, not "Send your first trace"
    assert page.get_by_text("Send your first trace").count() == 0
    view = follow(page, "Methods side by side")
    # one group per (protocol, variant): the label names both
    view.get_by_text(re.compile(r"Group: protocol.*variant.*daqn-all")).first.wait_for()
    view.screenshot(path=str(page.shots / "comparison_view.png"))
    view.get_by_text(re.compile(r"Group: protocol.*variant.*dqn")).first.wait_for()
    for column in ("protocol", "variant", "seed", "stage", "eval/reward", "Models"):  # headers, not the description's words
        view.get_by_text(column, exact=True).first.wait_for()
    assert "ae-all-seed0" not in view.inner_text("body")  # auto-encoder runs are filtered out of the comparison


def test_a_dqn_run_shows_its_lineage_source_data_and_model_and_links_to_its_auto_encoder(study, page):
    uri, experiment_id, runs = study
    run = runs["daqn-all-seed0"]
    page.goto(f"{uri}/#/experiments/{experiment_id}/runs/{run.info.run_id}")
    page.get_by_text("Description").first.wait_for()
    overview = page.inner_text("body")
    assert "run.py" in overview  # MLflow's own Source field
    assert "cartpole-all" in overview and "Pretraining" in overview  # the corpus, as a data set
    assert "daqn-all" in overview and f"runs:/{run.info.run_id}/daqn-all-seed0" in overview
    table = overview[overview.index("Parameters (") :].splitlines()  # "Parameters (N)", "Parameter", "Value", pairs
    keys = table[3 : 3 + 2 * int(table[0].split("(")[1].rstrip(")")) : 2]  # as MLflow lists them: as they were logged
    compared = [i for i, key in enumerate(keys) if key.startswith(("pretrain.", "transfer.", "seed"))]
    launched = [i for i, key in enumerate(keys) if key.startswith(("launch.", "tracking.", "study.", "tune."))]
    assert keys[0] == "overrides" and keys[1].startswith("pretrain.") and keys[-1].startswith("launch.")
    assert compared and launched and max(compared) < min(launched)  # what a reader compares first, how it ran last
    auto_encoder = follow(page, "its auto-encoder run")
    auto_encoder.get_by_text("ae-all-seed0").first.wait_for()
    assert run.data.tags["pretrain_run_id"] in auto_encoder.url
    auto_encoder.get_by_role("link", name="the DQN runs that took its encoder").wait_for()
    auto_encoder.screenshot(path=str(page.shots / "auto_encoder_run.png"))


def test_a_run_shows_its_learning_curve(study, page):
    uri, experiment_id, runs = study
    page.goto(f"{uri}/#/experiments/{experiment_id}/runs/{runs['dqn-seed1'].info.run_id}/model-metrics")
    page.get_by_text("dqn-seed1 (eval/reward)").first.wait_for()
    assert "reward" in page.inner_text("body")


def test_the_sweep_parent_holds_the_studys_figure_table_and_summaries(study, page):
    uri, experiment_id, runs = study
    parent = next(r for name, r in runs.items() if name.startswith("sweep-"))
    assert {"dqn/eval/reward", "daqn-all/eval/reward", "daqn-all/diff_vs_dqn"} <= set(parent.data.metrics)
    assert "daqn-all/p_improve" not in parent.data.metrics  # 2 seeds: below verdict.MIN_SEEDS, no P(improvement)
    page.goto(f"{uri}/#/experiments/{experiment_id}/runs/{parent.info.run_id}")
    page.get_by_text("A sweep on").first.wait_for()
    body = page.inner_text("body")
    assert "over none,all" in body and "Verdict" in body and "daqn-all vs dqn" in body  # the answer first
    assert body.index("daqn-all vs dqn") < body.index("A sweep on")
    page.goto(f"{uri}/#/experiments/{experiment_id}/runs/{parent.info.run_id}/artifacts")
    page.get_by_text("analysis", exact=True).first.click()
    page.get_by_text("curves.png").first.click()
    page.locator("img[src^='blob:']").first.wait_for()  # the figure itself, fetched through the server
    page.get_by_text("results.md").first.click()
    page.get_by_text("P(improve)").first.wait_for()
    assert parent.data.params["pretrain"] == "none,all" and parent.data.params["train.steps"] == "40"


@pytest.mark.parametrize("width, height", [(1280, 800), (1440, 900)])
def test_a_reviewer_reads_the_verdict_above_the_fold_two_clicks_from_the_experiments_list(study, browser, width, height,
                                                                                           request):  # fmt: skip
    """A fresh profile (a new browser context, MLflow's Assistant panel open, GenAI mode) on a laptop's screen: the
    experiments list, then clicks, counted, until every variant's one-line verdict shows whole in the first screen;
    each page a screenshot."""
    uri, _, runs = study
    parent = next(r for name, r in runs.items() if name.startswith("sweep-"))
    context = browser.new_context(viewport={"width": width, "height": height})
    page = context.new_page()
    page.set_default_timeout(LOAD_MS)
    shots = Path(os.environ.get("DAQN_BROWSER_SHOTS") or request.config._tmp_path_factory.getbasetemp())
    shots.mkdir(parents=True, exist_ok=True)
    clicks = 0

    def click(target) -> None:
        nonlocal clicks
        target.first.click()
        clicks += 1

    page.goto(f"{uri}/#/experiments")
    page.get_by_text("daqn-cartpole").first.wait_for()
    page.screenshot(path=str(shots / f"reviewer_{width}x{height}_1_experiments_list.png"))
    click(page.get_by_role("link", name="daqn-cartpole"))
    # whichever page MLflow opens the experiment on (GenAI's overview in a new profile), its description leads it
    newest = page.get_by_text("Newest verdict")
    newest.first.wait_for()
    assert parent.info.run_name in page.inner_text("body")
    page.screenshot(path=str(shots / f"reviewer_{width}x{height}_2_experiment.png"))
    click(page.locator("[data-component-id='mlflow.experiment.metadata_editor.expand_button']"))
    line = page.get_by_text(re.compile("^daqn-all vs dqn: .* 2 seeds: "))  # the study's one variant
    line.first.wait_for()
    box = line.first.bounding_box()
    assert box is not None and box["y"] + box["height"] <= height, f"the verdict ends at {box} on a {height}-px screen"
    assert page.get_by_text("Show more").count() == 0
    page.screenshot(path=str(shots / f"reviewer_{width}x{height}_3_verdict.png"))
    context.close()
    print(f"{clicks} clicks from the experiments list to the verdict at {width}x{height}")
    assert clicks <= 2


def test_a_run_shows_its_test_episode_in_place_and_the_parent_links_its_methods_side_by_side(study, page):
    """MLflow 3.18's artifact view shows a GIF as an image (it plays); the parent's description links the tiled one."""
    from daqn import video
    from daqn.tracking import ui

    uri, experiment_id, runs = study
    run = runs["daqn-all-seed0"]
    last = video.file_name(max(video.filmed_steps(["last"], 40, 20)))
    page.goto(f"{uri}/{ui.artifact_link(experiment_id, run.info.run_id, f'{video.FOLDER}/{last}')}")
    page.locator("img[src^='blob:']").first.wait_for()  # the GIF itself, in place
    page.screenshot(path=str(page.shots / "run_video.png"))
    parent = next(r for name, r in runs.items() if name.startswith("sweep-"))
    page.goto(f"{uri}/{ui.run_link(experiment_id, parent.info.run_id)}")
    tiled = follow(page, "dqn, daqn-all side by side")
    tiled.locator("img[src^='blob:']").first.wait_for()
    assert "side_by_side-seed0.gif" in tiled.url
    tiled.screenshot(path=str(page.shots / "parent_side_by_side.png"))


@pytest.fixture(scope="module")
def docs_site(tmp_path_factory) -> Path:
    """The documentation site, built as `make docs` builds it."""
    site = tmp_path_factory.mktemp("docs") / "site"
    built = warm.run([sys.executable, "-m", "mkdocs", "build", "-q", "-d", str(site)], cwd=ROOT, capture_output=True, text=True)
    assert built.returncode == 0, built.stderr[-2000:]
    return site


@pytest.mark.parametrize("width", [1280, 1440])
def test_no_table_of_the_docs_site_runs_past_its_page(browser, docs_site, width):
    """The readthedocs theme keeps a cell on one line; docs/css/tables.css lets cells wrap. Every table of every
    page, the results' included, fits the page's width at a laptop's screen sizes."""
    site = docs_site
    pages = sorted(site.rglob("index.html"))
    assert len([p for p in pages if p.parent.parent.name == "results"]) >= 20  # one page per study or measurement
    viewed = browser.new_page(viewport={"width": width, "height": 900})
    tables, wide = 0, []
    for html in pages:
        viewed.goto(html.as_uri())
        overflowing = viewed.evaluate(
            "() => [...document.querySelectorAll('.rst-content table')].map(t => t.scrollWidth > t.clientWidth + 1)"
        )
        tables += len(overflowing)
        wide += [str(html.relative_to(site))] * sum(overflowing)
    viewed.close()
    assert tables > 50 and not wide, f"{len(wide)} of {tables} tables wider than the page at {width} px: {sorted(set(wide))}"
