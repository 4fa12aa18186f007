import os

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Tests never read or fill the user's cache (~/.cache/omnibench).

    ``make test`` passes ``OMNIBENCH_TEST_CACHE``, a folder it made empty, so
    that its `omnibench check` after pytest reuses the renders of the tests
    (tests/test_check.py renders the quick suite); otherwise a fresh folder.
    """
    given = os.environ.get("OMNIBENCH_TEST_CACHE")
    os.environ["OMNIBENCH_CACHE"] = given or str(tmp_path_factory.mktemp("omnibench-cache"))
    yield


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def html_selfcheck():
    """``check(report_html) -> dict``: the report's self-check in headless Chromium (skips without it).

    The page's script writes what it found into ``div#omnibench-selfcheck``
    (``status``, ``images`` decoded, ``broken`` images, script ``errors``);
    Chromium dumps the DOM after running it.
    """
    import re
    import shutil
    import subprocess

    def check(html_path):
        # looked up here, so that a test's other checks have run before a skip
        chromium = shutil.which("chromium") or shutil.which("chromium-browser")
        if chromium is None:
            pytest.skip("chromium is not installed (make setup installs it as root)")
        proc = subprocess.run(
            [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--virtual-time-budget=10000", "--dump-dom", html_path.as_uri()],
            capture_output=True, text=True, timeout=120)
        m = re.search(r'<div id="omnibench-selfcheck"([^>]*)>', proc.stdout)
        assert m, proc.stderr[-2000:]
        return dict(re.findall(r'data-(\w+)="([^"]*)"', m.group(1)))

    return check
