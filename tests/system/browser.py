"""A headless Chromium for the HMI's tests: Debian's ``chromium`` driven through its ``chromedriver`` by Selenium.

:func:`chromium` yields a WebDriver, or skips the test saying what is missing (``launch_scripts/setup.sh
--test`` installs both as root). :data:`READ_PAGE` reads, in one step of the page's own thread (so no redraw
falls between two reads), every value the tests compare with the bag.
"""

from __future__ import annotations

import contextlib
import shutil
from typing import Iterator

import pytest

#: what the page shows, read from its DOM in one go (``data-value`` holds each number in full precision)
READ_PAGE = """
const value = (id) => { const e = document.getElementById(id); return e ? e.dataset.value : null; };
const rows = (table) => Array.from(document.querySelectorAll(`#${table} tbody tr[id]`)).map((row) => ({
  id: row.id, t: row.dataset.t, cells: Array.from(row.cells).map((c) => c.dataset.value ?? c.textContent)}));
return {sim_t: value("sim-time"), grid_t: value("grid-time"), v_substation: value("v-substation"),
        p_substation: value("p-substation"), q_substation: value("q-substation"), losses_kw: value("losses-kw"),
        selected_v: value("selected-v"), inverters: rows("inverters"), meters: rows("meters"),
        events: Array.from(document.querySelectorAll("#events li")).map((li) => [li.dataset.kind, li.textContent]),
        connection: document.getElementById("connection").textContent};
"""


@contextlib.contextmanager
def chromium(width: int = 1600, height: int = 1200) -> Iterator[object]:
    """A headless Chromium window of ``width`` x ``height``, closed afterwards."""
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("needs Debian's chromium and chromium-driver (launch_scripts/setup.sh --test installs them "
                    "as root)")
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     f"--window-size={width},{height}"):
        options.add_argument(argument)
    session = webdriver.Chrome(service=Service(driver), options=options)
    try:
        yield session
    finally:
        session.quit()


def wait_until(session: object, predicate, timeout_s: float, what: str):
    """Poll ``predicate(session)`` until it is truthy (its value returned) or fail naming ``what``."""
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait
    try:
        return WebDriverWait(session, timeout_s, poll_frequency=0.2).until(predicate)
    except TimeoutException:
        pytest.fail(f"the page did not show {what} within {timeout_s:g} s: {session.execute_script(READ_PAGE)}")
