"""The Prefect UI, driven like a user would: headless Debian chromium through Playwright,
against a real ``prefect server`` on 127.0.0.1 with the ``egoengine-process`` pool, the
deployments of prefect.yaml and a process worker.

1. Start a convert run from the deployment's run form (the pydantic ``ConvertParams``
   rendered by the UI), wait for it to complete, find the episode in the store.
2. A run with one broken episode ends Failed; fix the episode, click Retry on the run's
   page: only that episode's stages run again (the good one's artifacts are untouched).
3. Start a train run from the ``train`` deployment's form (``TrainParams``) on a small
   store, wait for it to complete, find the model folder it was asked to write.
4. Start an evaluate run from the ``evaluate`` deployment's form (``EvaluateParams``) on a
   tiny XHand model folder (one short trial of mustard at the test image size), wait for it
   to complete, find its ``eval.json`` and grid video.

Needs ``chromium`` (``make test`` installs Debian's package when root) and the
``playwright`` Python package (test extra); without chromium the module is skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import urllib.request
from pathlib import Path

import pytest

from tests.test_deploy import FAST, PrefectStack, _episode

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.filterwarnings("ignore::DeprecationWarning"),
              pytest.mark.skipif(CHROMIUM is None, reason="no chromium (make test installs it)")]


def _api(url: str, path: str, body: dict | None = None):
    req = urllib.request.Request(url + path, data=json.dumps(body or {}).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=20) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    """(ui url, api url, tmp dir, deployment id) with server + pool + deploy + worker."""
    tmp = tmp_path_factory.mktemp("ui")
    for task, seed in (("flower", 0), ("mustard", 1)):
        _episode(tmp, task, seed).rename(tmp / f"{task}_src")
    with PrefectStack(tmp) as stack:
        stack.worker("worker")
        dep = next(d for d in _api(stack.api, "/deployments/filter") if d["name"] == "convert")
        yield stack.ui, stack.api, tmp, dep["id"]


@pytest.fixture()
def page():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        pg = browser.new_page(viewport={"width": 1400, "height": 1000})
        pg.set_default_timeout(60_000)
        yield pg
        browser.close()


def _dismiss_popups(pg) -> None:
    skip = pg.get_by_role("button", name="Skip")
    if skip.count() and skip.first.is_visible():
        skip.first.click()


def _prop(pg, label: str):
    """The form property whose label is ``label``."""
    return pg.locator(".schema-form-property").filter(
        has=pg.locator(".schema-form-property__label", has_text=label)).last


def _fill_list(pg, label: str, values: list[str]) -> None:
    prop = _prop(pg, label)
    fields = prop.locator("input, textarea")
    for i, v in enumerate(values):
        n = fields.count()
        prop.get_by_role("button", name="Add item").click()
        deadline = time.monotonic() + 30
        while fields.count() <= n:  # the new item's field is rendered
            assert time.monotonic() < deadline, f"{label}: Add item added no field"
            pg.wait_for_timeout(100)
        fields.nth(n).fill(v)


def _runs(api: str, dep_id: str) -> list[str]:
    return [r["id"] for r in _api(api, "/flow_runs/filter", {
        "deployments": {"id": {"any_": [dep_id]}}})]


def _fill(pg, label: str, value: str) -> None:
    _prop(pg, label).locator("input, textarea").first.fill(value)


def _run_from_form(pg, ui: str, api: str, dep_id: str, videos: list[str], store: str) -> str:
    """Fill the convert deployment's run form and submit; returns the new flow run's id."""
    known = set(_runs(api, dep_id))
    pg.goto(f"{ui}/deployments/deployment/{dep_id}/run")
    pg.get_by_text("Videos", exact=True).wait_for()
    _dismiss_popups(pg)
    _fill_list(pg, "Videos", videos)
    _fill(pg, "Store", store)
    _fill_list(pg, "Overrides", FAST)
    _fill(pg, "Retries", "0")
    return _submit(pg, api, dep_id, known)


def _submit(pg, api: str, dep_id: str, known: set[str]) -> str:
    """Click the form's Submit; returns the id of the flow run it created."""
    _dismiss_popups(pg)  # the community popup may have come up while the form was filled
    pg.get_by_role("button", name="Submit").click()
    deadline = time.monotonic() + 60
    while not (new := set(_runs(api, dep_id)) - known):
        if time.monotonic() > deadline:
            shot = Path(os.environ.get("EGOENGINE_UI_SHOTS", "/tmp")) / "ui_submit_failed.png"
            pg.screenshot(path=str(shot), full_page=True)
            raise AssertionError(f"the run form created no flow run; screenshot: {shot}")
        time.sleep(0.5)
    (run_id,) = new
    return run_id


def _wait_state(api: str, run_id: str, done: set[str], timeout_s: float = 420) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with urllib.request.urlopen(f"{api}/flow_runs/{run_id}", timeout=20) as r:
            fr = json.loads(r.read())
        if fr["state_type"] in done:
            return fr
        time.sleep(2)
    raise AssertionError(f"flow run {run_id} did not reach {done}: {fr['state_type']}")


def _committed(store: Path, stage: str) -> dict[str, float]:
    d = store / "artifacts" / stage
    return {p.name: (p / "manifest.json").stat().st_mtime
            for p in (d.iterdir() if d.exists() else []) if not p.name.startswith(".")}


def test_run_from_the_ui_form(deployed, page) -> None:
    ui, api, tmp, dep_id = deployed
    ep = tmp / "flower_a"
    shutil.copytree(tmp / "flower_src", ep)
    store = tmp / "store_a"
    run_id = _run_from_form(page, ui, api, dep_id, [str(ep)], str(store))
    fr = _wait_state(api, run_id, {"COMPLETED", "FAILED", "CRASHED"})
    assert fr["state_type"] == "COMPLETED", fr["state"]
    assert fr["parameters"]["params"]["videos"] == [str(ep)]
    page.goto(f"{ui}/runs/flow-run/{run_id}")  # the run's page shows it done
    page.get_by_text("Completed").first.wait_for()
    for stage in ("ingest", "twin", "retarget", "solve", "render", "commit"):
        assert len(_committed(store, stage)) == 1, stage
    from engine.store.store import DatasetStore
    assert [e.id for e in DatasetStore(store).episodes()] == ["flower_seed0"]  # in the store


def test_retry_a_failed_run_reruns_only_the_failed_episode(deployed, page) -> None:
    ui, api, tmp, dep_id = deployed
    good, bad = tmp / "flower_b", tmp / "mustard_b"
    shutil.copytree(tmp / "flower_src", good)
    shutil.copytree(tmp / "mustard_src", bad)
    (bad / "hands.npz").rename(tmp / "hands.npz.aside")  # a broken episode folder
    store = tmp / "store_b"
    run_id = _run_from_form(page, ui, api, dep_id, [str(good), str(bad)], str(store))
    fr = _wait_state(api, run_id, {"COMPLETED", "FAILED", "CRASHED"})
    assert fr["state_type"] == "FAILED", fr["state"]
    before = {s: _committed(store, s) for s in ("ingest", "twin", "retarget", "solve",
                                                 "render", "commit")}
    assert all(len(v) == 1 for v in before.values()), before  # the good episode landed
    (tmp / "hands.npz.aside").rename(bad / "hands.npz")  # the user fixes the folder
    page.goto(f"{ui}/runs/flow-run/{run_id}")
    _dismiss_popups(page)
    page.get_by_role("button", name="Retry").click()
    confirm = page.get_by_role("button", name="Retry").last  # the confirmation dialog
    if confirm.is_visible():
        confirm.click()
    _wait_state(api, run_id, {"SCHEDULED", "PENDING", "RUNNING", "COMPLETED"}, 120)
    fr = _wait_state(api, run_id, {"COMPLETED", "FAILED", "CRASHED"})
    assert fr["state_type"] == "COMPLETED", fr["state"]
    assert fr["run_count"] >= 2
    after = {s: _committed(store, s) for s in before}
    for s in before:
        assert len(after[s]) == 2, s  # the fixed episode ran
        for key, mtime in before[s].items():
            assert after[s][key] == mtime, (s, key)  # the good one was not recomputed


def test_train_from_the_ui_form(deployed, page) -> None:
    from engine.policy.io import load_policy
    from engine.store.store import DatasetStore
    from tests.test_train import TINY_SET, write

    ui, api, tmp, _ = deployed
    dep_id = next(d["id"] for d in _api(api, "/deployments/filter") if d["name"] == "train")
    store, model = tmp / "train_store", tmp / "model_ui"
    ds = DatasetStore(store, create=True)
    write(ds, "m0", 0, 6)
    write(ds, "m1", 1, 5)
    t0 = time.monotonic()
    known = set(_runs(api, dep_id))
    page.goto(f"{ui}/deployments/deployment/{dep_id}/run")
    page.get_by_text("Store", exact=True).wait_for()
    _dismiss_popups(page)
    _fill(page, "Store", str(store))
    _prop(page, "Out").get_by_role("button", name="str").click()  # str | None: pick str
    _fill(page, "Out", str(model))
    _fill(page, "Steps", "3")
    _fill(page, "Checkpoint Every", "2")
    _fill_list(page, "Overrides", TINY_SET)
    _fill(page, "Num Workers", "0")
    _fill(page, "Retries", "0")
    run_id = _submit(page, api, dep_id, known)
    fr = _wait_state(api, run_id, {"COMPLETED", "FAILED", "CRASHED"}, 300)
    assert fr["state_type"] == "COMPLETED", fr["state"]
    params = fr["parameters"]["params"]
    assert (params["store"], params["out"], params["steps"]) == (str(store), str(model), 3)
    page.goto(f"{ui}/runs/flow-run/{run_id}")
    page.get_by_text("Completed").first.wait_for()
    record = json.loads((model / "train.json").read_text())  # the model folder is there
    assert record["steps"] == 3 and record["episodes"] == ["m0", "m1"]
    assert load_policy(model).stats.action.names == [f"a{i}" for i in range(4)]
    print(f"train from the UI form: {time.monotonic() - t0:.1f} s from the form to the model")


def _select(pg, label: str, option: str) -> None:
    """Pick ``option`` in the form's select (a Literal field) whose label is ``label``,
    with the keyboard as a user can: focus, ArrowDown opens the options, the arrows move
    the highlight, Enter picks it (a mouse click on an option does not register under
    headless chromium here)."""
    prop = _prop(pg, label)
    control = prop.locator(".p-select-button__control").first
    control.focus()
    highlighted = pg.locator(".p-select-option--highlighted")
    control.press("ArrowDown")  # opens the options (highlighting the second one)
    pg.locator(".p-select-option").first.wait_for()
    for key in ["ArrowUp"] * 8 + ["ArrowDown"] * 8:  # up to the first, then down
        if highlighted.count() and highlighted.first.inner_text().strip() == option:
            pg.keyboard.press("Enter")
            break
        control.press(key)
        pg.wait_for_timeout(300)
    value = prop.locator(".p-select-button__value")
    deadline = time.monotonic() + 10
    while value.inner_text().strip() != option and time.monotonic() < deadline:
        pg.wait_for_timeout(200)  # the form shows the pick a moment later
    assert value.inner_text().strip() == option, \
        f"{label}: picked {value.inner_text()!r}, not {option!r}"


def _tiny_xhand_model(folder: Path) -> Path:
    """A tiny untrained policy folder with the XHand's (right hand) columns: what the
    evaluate form needs is a loadable model of a registered robot (save_policy)."""
    from engine.policy import FlowMatchingPolicy, PolicyConfig, save_policy
    from engine.policy.normalize import FeatureStats, NormStats
    from engine.robots import XHAND
    from tests.test_train import TINY

    def feat(names: list[str]) -> FeatureStats:
        n = len(names)
        return FeatureStats(names, [0.0] * n, [1.0] * n, [-1.0] * n, [1.0] * n)

    stats = NormStats(XHAND.robot_type, feat(XHAND.proprio_names("right")),
                      feat(XHAND.action_names("right")), 10, ["e0"])
    save_policy(FlowMatchingPolicy(PolicyConfig(**TINY), stats), folder)
    return folder


def test_evaluate_from_the_ui_form(deployed, page) -> None:
    ui, api, tmp, _ = deployed
    dep_id = next(d["id"] for d in _api(api, "/deployments/filter")
                  if d["name"] == "evaluate")
    model, out = _tiny_xhand_model(tmp / "model_eval"), tmp / "eval_ui"
    t0 = time.monotonic()
    known = set(_runs(api, dep_id))
    page.goto(f"{ui}/deployments/deployment/{dep_id}/run")
    page.get_by_text("Model", exact=True).wait_for()
    _dismiss_popups(page)
    _fill(page, "Model", str(model))
    _select(page, "Task", "mustard")
    _fill(page, "Trials", "1")
    _prop(page, "Out").get_by_role("button", name="str").click()  # str | None: pick str
    _fill(page, "Out", str(out))
    _prop(page, "Max Steps").get_by_role("button", name="int").click()
    _fill(page, "Max Steps", "6")
    _fill_list(page, "Overrides", ["synth.width=96", "synth.height=72"])
    run_id = _submit(page, api, dep_id, known)
    fr = _wait_state(api, run_id, {"COMPLETED", "FAILED", "CRASHED"}, 300)
    assert fr["state_type"] == "COMPLETED", fr["state"]
    params = fr["parameters"]["params"]
    assert (params["model"], params["task"], params["trials"], params["out"]) == \
        (str(model), "mustard", 1, str(out))
    page.goto(f"{ui}/runs/flow-run/{run_id}")
    page.get_by_text("Completed").first.wait_for()
    record = json.loads((out / "eval.json").read_text())  # the evaluation is there
    assert record["format"] == "egoengine-eval" and record["task"] == "mustard"
    assert record["seeds"] == [2000] and record["sr"]["mustard"]["trials"] == 1
    (trial,) = record["trials"]
    assert trial["steps"] == 6 and trial["frames"] == 7 and trial["error"] is None
    assert record["config"]["synth"]["width"] == 96
    assert (out / "grid.mp4").is_file() and (out / "contact_sheet.png").is_file()
    print(f"evaluate from the UI form: {time.monotonic() - t0:.1f} s from the form to "
          "eval.json")
