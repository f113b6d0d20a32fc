"""The Dagster UI in a real browser: headless Chromium (Debian's `chromium`, driven by its
`chromidriver` through Selenium) opens `ilsg ui`, finds the asset groups and their assets in the
lineage pages, sees the figure of E1's report section render, launches a drop partition's
materialization with the UI's own buttons and watches its run page until it succeeds. Every check
reads what the page shows, so a UI that renders nothing fails. A screenshot of each step is kept in
the test's tmp folder (`screens/`)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from ilsg_assets.definitions import defs as load_defs
from tests.ilsg_cli.conftest import UI_DROP

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
INSTALL = "apt-get install -y chromium chromium-driver  (`make test` installs them as root)"
#: Clicks the last visible element an XPath finds, in the page itself: React re-renders often, and
#: an element found first and clicked later may be gone by then.
CLICK = """const r = document.evaluate(arguments[0], document, null, XPathResult.ORDERED_NODE_SNAPSHOT_TYPE, null);
for (let i = r.snapshotLength - 1; i >= 0; i--) {
  const el = r.snapshotItem(i);
  if (el.getClientRects().length) { el.scrollIntoView({block: 'center'}); el.click(); return true; }
}
return false;"""


@pytest.fixture
def browser():
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not shutil.which(p)]
    if missing:
        pytest.fail(f"no {', '.join(missing)}: {INSTALL}", pytrace=False)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # STACK-NOTES: headless=new and no sandbox here (root, no user namespaces); nothing but the UI on the network.
    for arg in ("--headless=new", "--no-sandbox", "--disable-background-networking", "--disable-dev-shm-usage",
                "--disable-gpu", "--window-size=1600,1000"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)  # Debian's driver: no download
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


class Page:
    """The browser on the UI, with the few moves a person makes, and a screenshot per step."""

    def __init__(self, driver, port: int, screens: Path):
        self.driver, self.base, self.screens, self.step = driver, f"http://127.0.0.1:{port}", screens, 0
        screens.mkdir(parents=True, exist_ok=True)

    def open(self, path: str) -> None:
        self.driver.get(self.base + path)

    def text(self) -> str:
        return self.driver.execute_script("return document.body ? document.body.innerText : ''")

    def dismiss(self) -> None:
        """A fresh instance first shows 'Join the Dagster community' over the page: Skip it."""
        self.driver.execute_script(CLICK, "//*[@role='dialog'][.//*[contains(text(), 'Join the Dagster "
                                          "community')]]//button[normalize-space()='Skip']")

    def wait_for(self, what: str, check, timeout_s: float = 60.0, reload_s: float | None = None):
        """Wait until `check()` gives something true (re-reading the page; reloading it every
        `reload_s`), dismissing the community dialog meanwhile; returns what it gave."""
        deadline, reloaded = time.time() + timeout_s, time.time()
        while True:
            self.dismiss()
            value = check()
            if value:
                return value
            if time.time() > deadline:
                self.shot(f"timeout_{what.replace(' ', '_')}")
                pytest.fail(f"the UI did not show {what} within {timeout_s:.0f} s; it shows:\n{self.text()[:2000]}")
            if reload_s is not None and time.time() - reloaded > reload_s:
                self.driver.refresh()
                reloaded = time.time()
            time.sleep(0.5)

    def click(self, xpath: str, what: str, timeout_s: float = 60.0) -> None:
        self.wait_for(what, lambda: self.driver.execute_script(CLICK, xpath), timeout_s)

    def shows(self, *words: str):
        return lambda: all(w in self.text() for w in words)

    def shot(self, name: str) -> Path:
        self.step += 1
        path = self.screens / f"{self.step:02d}_{name}.png"
        self.driver.save_screenshot(str(path))
        return path


def _groups() -> dict[str, list[str]]:
    """Each asset group of the definitions and its assets."""
    out: dict[str, list[str]] = {}
    for spec in load_defs().resolve_all_asset_specs():
        out.setdefault(spec.group_name, []).append(spec.key.to_user_string())
    return out


def _rendered_images(driver) -> list[int]:
    """Widths of the embedded PNG figures the page has decoded (0: an image that did not render)."""
    return driver.execute_script(
        "return Array.from(document.images).filter(i => i.src.startsWith('data:image/png'))"
        ".map(i => (i.complete ? i.naturalWidth : 0))")


def test_the_ui_shows_the_graph_renders_e1s_figure_and_runs_a_partition_from_its_buttons(ui_server, browser,
                                                                                         tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    port, home = ui_server
    page = Page(browser, port, tmp_path / "screens")
    groups = _groups()
    assert {"ingest", "mdp", "learning", "experiments", "reports", "warehouse"} <= set(groups)

    # 1. The global lineage: every asset group, in the tree and in the graph.
    page.open("/asset-groups")
    page.wait_for("the asset groups", page.shows("Global asset lineage", *groups))
    page.shot("lineage_groups")
    # 2. A group's lineage: its assets drawn as the graph's nodes (groups that fit the window: the
    # graph draws only the nodes in view).
    for group in ("ingest", "mdp"):
        page.open(f"/locations/ilsg/asset-groups/{group}/lineage")
        page.wait_for(f"the assets of group {group}", page.shows(*groups[group]))
        page.shot(f"lineage_{group}")

    # 3. Launch drop_job's assets for the drop's partition from the asset's own buttons. The sensor
    # adds the partition first; the run queues behind automation's chain (one run at a time).
    page.open("/assets/raw_trajectories")
    page.wait_for("the drop's partition", page.shows("Latest materialization", UI_DROP), timeout_s=180, reload_s=10)
    page.click("//button[normalize-space()='Materialize…']", "the Materialize button")
    page.click("//*[@role='dialog']//button[normalize-space()='Confirm']", "the multi-asset notice")  # drop_job's siblings
    page.click("//*[@role='dialog']//*[contains(text(), 'Select a partition')]", "the partition selector")
    page.click(f"//*[normalize-space(text())='{UI_DROP}'][not(ancestor::*[@role='dialog'])]", "the drop in the list")
    # Escape closes the list, not the dialog: sent to whatever has the focus when it is dispatched, as a
    # user's key would be (the focused element itself may be re-rendered in between: a stale reference).
    ActionChains(browser).send_keys(Keys.ESCAPE).perform()
    page.wait_for("one partition selected", page.shows("1 partition", "Launch 1 run"))
    page.shot("launch_dialog")
    page.click("//*[@role='dialog']//button[normalize-space()='Launch 1 run']", "the launch button")
    # The UI opens the run from the toast it shows for a few seconds; a toast gone before it could be
    # clicked (a busy machine) leaves the runs list, whose newest manually launched run is the one launched.
    toast = "//*[contains(., 'Launched run')]/following::button[normalize-space()='View'][1]"
    deadline = time.time() + 15
    while not browser.execute_script(CLICK, toast) and time.time() < deadline:
        time.sleep(0.3)
    if "/runs/" not in browser.current_url:
        page.open("/runs")
        # The newest manually launched run's ID link (the list is newest first).
        newest = "(//*[contains(text(), 'Manually launched')])[1]/preceding::a[contains(@href, '/runs/')][1]"
        page.click(newest, "the launched run in the runs list", timeout_s=120)
    page.wait_for("the run page", lambda: "/runs/" in browser.current_url)
    run_id = browser.current_url.rstrip("/").split("/runs/")[1].split("?")[0]
    # 4. Its run page, until it says it succeeded: the steps of drop_job, for the drop's partition.
    page.wait_for("the run's success", page.shows("Success", "raw_drop"), timeout_s=900, reload_s=30)
    assert UI_DROP in page.text() and run_id[:8] in page.text()
    page.shot("run_success")
    page.open("/runs")
    page.wait_for("the run in the runs list", page.shows(run_id[:8]), reload_s=10)
    page.shot("runs_list")

    # 5. E1's asset page: the report section's figures, rendered in the browser (decoded, with a width).
    page.open("/assets/e1_methods")
    page.wait_for("e1_methods materialized", page.shows("report_section"), timeout_s=900, reload_s=15)
    page.click("//td[normalize-space()='report_section']/following-sibling::td//*[contains(text(), 'Show Markdown')]",
               "the report section")
    widths = page.wait_for("the report section's figures", lambda: [w for w in _rendered_images(browser) if w > 0])
    assert len(widths) >= 1 and min(widths) > 100
    assert "E1" in page.text() and "crr" in page.text()
    browser.execute_script("document.querySelector(\"img[src^='data:image/png']\").scrollIntoView()")
    page.shot("e1_figure")
    assert len(list(page.screens.glob("*.png"))) >= 7
