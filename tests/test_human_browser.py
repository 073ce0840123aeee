"""End to end in a real headless browser (Debian's Chromium driven by Selenium): a tiny human-mode
PrefPPO run on point_mass whose every query is answered by clicks (and key presses) on the
labelling page, each the answer the ground truth prefers. The ground truth is read by the test
from the store's segment metadata — never from the page, which shows only the videos. The run
finishes, the labels in SQLite are exactly the clicks (an undone click kept as undone), and the
learned policy beats a random one.

The browser is required: without ``chromium`` and ``chromedriver`` on PATH this test fails (CI
installs them: ``.ci/run``)."""

import os
import shutil
import threading
import time

import pytest

from pbrl_jax.human.store import Store

BROWSER_CONFIG = [  # point_mass, one seed, 32 labels in 4 sessions
    "env=point_mass", "num_seeds=1", "num_envs=32", "episode_length=20", "rollout_length=20",
    "total_env_steps=25600", "eval_every=10", "num_eval_envs=32", "ppo.hidden=(16,16)",
    "ppo.num_minibatches=2", "ppo.learning_rate=3e-3", "reward_model.hidden=(32,32)",
    "reward_model.batch_size=8", "reward_model.updates_per_session=50", "feedback.budget=32",
    "feedback.queries_per_session=8", "feedback.session_every=4", "feedback.segment_length=10",
    "feedback.segments_per_iter=16", "feedback.pool_capacity=64", "feedback.candidates_factor=4",
    "prefppo.pretrain_steps=640", "prefppo.knn_samples=32"]


def human_config(out_dir):
    import pbrl_jax
    from pbrl_jax.config import apply_overrides
    from pbrl_jax.human.config import human_defaults

    c = apply_overrides(pbrl_jax.default_config(), BROWSER_CONFIG)
    c.feedback.source = "human"
    c.human = human_defaults()
    c.human.port, c.human.width, c.human.height, c.human.poll_s = 0, 96, 96, 0.05
    c.out = str(out_dir)
    return c


def _driver():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if not (chromium and driver_path):
        pytest.fail("the browser test needs Debian's Chromium: apt-get install -y chromium chromium-driver "
                    f"(found chromium={chromium}, chromedriver={driver_path})")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--autoplay-policy=no-user-gesture-required", "--window-size=1000,800"):
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(driver_path), options=options)


def test_browser_labels_a_human_run_end_to_end(tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from pbrl_jax.human.loop import train_human

    out = tmp_path / "run"
    result, failure = {}, []

    def trainer():
        try:
            result["run"] = train_human(human_config(out), progress=False)
        except BaseException as e:  # noqa: BLE001 - reported by the test
            failure.append(e)

    thread = threading.Thread(target=trainer, daemon=True)
    thread.start()
    url_file = out / "human" / "url.txt"
    deadline = time.time() + 300
    while not url_file.exists() and not failure and time.time() < deadline:
        time.sleep(0.1)
    assert not failure, failure
    driver = _driver()
    clicks, undone = {}, []
    try:
        driver.get(url_file.read_text().strip())
        store = Store(str(out / "human" / "labels.sqlite"))
        body = driver.find_element(By.TAG_NAME, "body")
        shot = False
        while thread.is_alive() and time.time() < deadline:
            qid = driver.find_element(By.ID, "videos").get_attribute("data-query-id")
            if not qid or int(qid) in clicks:
                time.sleep(0.05)
                continue
            q = store.query(int(qid))
            left, right = q["meta"]["gt_return"]  # the test's knowledge, not the page's
            want = "left" if left > right else "right" if right > left else "equal"
            if not shot:  # the page with its first query, for docs/
                time.sleep(0.5)
                driver.save_screenshot(str(tmp_path / "page.png"))
                shot = True
            if not undone:  # first query: a wrong click, undone with the U key, then the right one
                wrong = "right" if want == "left" else "left"
                driver.find_element(By.ID, f"btn-{wrong}").click()
                _wait_for(store, int(qid), lambda v, w=wrong: v == w)
                body.send_keys("u")
                _wait_for(store, int(qid), lambda v: v is None)
                undone.append((int(qid), wrong))
            if len(clicks) % 2 and want != "equal":  # every other answer by keyboard shortcut
                body.send_keys(Keys.ARROW_LEFT if want == "left" else Keys.ARROW_RIGHT)
            else:
                driver.find_element(By.ID, f"btn-{want}").click()
            clicks[int(qid)] = want
            _wait_for(store, int(qid), lambda v: v is not None)
        thread.join(timeout=300)
        assert not failure, failure
        assert "run" in result, "the run did not finish"
    finally:
        driver.quit()
    summary = result["run"].summary
    labels = store.labels(live_only=False)
    live = {lab["query_id"]: lab["value"] for lab in labels if lab["undone"] is None}
    assert live == clicks  # exactly the clicks: none lost, none extra
    assert [(lab["query_id"], lab["value"]) for lab in labels if lab["undone"] is not None] == undone
    assert summary["labels_used"] == 32 and len(clicks) == 32
    assert all(lab["response_s"] is not None and lab["response_s"] >= 0 for lab in labels)
    final, rand = summary["final_gt_return"], summary["random_gt_return"]
    assert final > rand, (final, rand)  # the issue's bar; 32 labels is far from the scripted tests' 200
    shutil.copy(tmp_path / "page.png", os.environ.get("PBRL_SCREENSHOT", str(tmp_path / "copy.png")))


def _wait_for(store, qid, cond, timeout=20.0):
    """Until query ``qid``'s live label in the store satisfies ``cond`` (the page's request landed)."""
    end = time.time() + timeout
    while not cond(store.query(qid)["value"]):
        if time.time() > end:
            raise AssertionError("timed out waiting for the page")
        time.sleep(0.02)
