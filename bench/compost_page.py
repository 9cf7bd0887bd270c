"""Look at the plant page as a person would: headless Chromium (Debian's
chromium + chromedriver through selenium) signs in on the sign-in page,
loads the plant page, waits until the map and a windrow's daily series are
drawn, reads what is on screen (and, when asked, the plan and alerts of a
night and the windrow's printable hygienisation record) and keeps
screenshots. Used by the page test and by `turner bench compost`.

The server's self-signed certificate is trusted by its key alone
(``--ignore-certificate-errors-spki-list``), not by ignoring every error.
"""

from __future__ import annotations

import base64
import hashlib
import shutil
import tempfile
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import serialization

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def spki_sha256(cert_pem: Path) -> str:
    cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    spki = cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    return base64.b64encode(hashlib.sha256(spki).digest()).decode()


def look_at_page(
    url: str,
    cert_pem: Path,
    screenshot: Path,
    windrow: str | None = None,
    timeout_s: float = 60.0,
    sign_in: tuple[str, str] | None = None,
    plan_date: str | None = None,
) -> dict[str, Any]:
    """Open ``url`` (signing in with ``sign_in`` = (name, password) when the server
    asks) and return what the page shows (windrows, days in the series...);
    with ``plan_date`` also the plan and alerts of that night and the
    windrow's hygienisation record."""
    from selenium import webdriver
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select, WebDriverWait

    profile = tempfile.mkdtemp(prefix="turner-chromium-")
    opts = Options()
    opts.binary_location = CHROMIUM
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--window-size=1600,900",
        f"--ignore-certificate-errors-spki-list={spki_sha256(cert_pem)}",
    ):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        driver.set_page_load_timeout(timeout_s)
        driver.get(url)
        # A page that navigates (sign-in, the report) replaces its elements: retry then.
        wait = WebDriverWait(
            driver, timeout_s, ignored_exceptions=(StaleElementReferenceException,)
        )
        if sign_in is not None:
            wait.until(lambda d: d.find_elements(By.ID, "login-name"))
            driver.find_element(By.ID, "login-name").send_keys(sign_in[0])
            driver.find_element(By.ID, "login-password").send_keys(sign_in[1])
            driver.find_element(By.ID, "login-button").click()
            wait.until(lambda d: not d.current_url.rstrip("/").endswith("/login"))
        wait.until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-series-days"))
        if windrow is not None:
            Select(driver.find_element(By.ID, "windrow-select")).select_by_value(windrow)
            wait.until(
                lambda d: (
                    windrow in d.find_element(By.ID, "series-title").text
                    and d.execute_script("return document.getElementById('series').data.length") > 0
                )
            )
        info = driver.execute_script(
            """
            const map = document.getElementById('map'), series = document.getElementById('series');
            const windrows = map.data.filter(t => t.fill === 'toself');
            return {
              title: document.title,
              windrows: windrows.map(t => t.name),
              windrow_colours: windrows.map(t => t.fillcolor),
              series_traces: series.data.length,
              series_days: series.data[0].x.length,
              turning_marks: (series.layout.shapes || []).length,
              series_title: document.getElementById('series-title').textContent,
              status: document.getElementById('status').textContent,
              map_svg: !!map.querySelector('svg.main-svg'),
              jobs: [...document.querySelectorAll('#jobs-list li.job')].map(e => e.textContent),
              series_svg: !!series.querySelector('svg.main-svg'),
            };
            """
        )
        screenshot.parent.mkdir(parents=True, exist_ok=True)
        if plan_date is not None:
            driver.execute_script(
                "const e = document.getElementById('plan-date'); e.value = arguments[0];"
                "e.dispatchEvent(new Event('change'));",
                plan_date,
            )
            wait.until(
                lambda d: (
                    d.find_element(By.TAG_NAME, "body").get_attribute("data-plan-day") == plan_date
                )
            )
            info["plan_items"] = [
                e.text for e in driver.find_elements(By.CSS_SELECTOR, "#plan-list li")
            ]
            info["plan_due"] = driver.find_element(By.TAG_NAME, "body").get_attribute(
                "data-plan-due"
            )
            info["alerts"] = [
                e.text for e in driver.find_elements(By.CSS_SELECTOR, "#alerts-list li.alert")
            ]
        driver.save_screenshot(str(screenshot))
        info["screenshot"] = str(screenshot)
        if plan_date is not None:
            driver.find_element(By.ID, "report-link").click()
            wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "p.verdict"))
            info["report_title"] = driver.find_element(By.TAG_NAME, "h1").text
            info["report_verdict"] = driver.find_element(By.CSS_SELECTOR, "p.verdict").text
            info["report_proof_days"] = (
                len(driver.find_elements(By.CSS_SELECTOR, "table.proof tr")) - 1
            )
            report_shot = screenshot.with_name(screenshot.stem + "-report.png")
            driver.save_screenshot(str(report_shot))
            info["report_screenshot"] = str(report_shot)
        return info
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
