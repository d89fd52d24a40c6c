"""Debian's headless Chromium through Selenium (chromium-driver), as the view's test and bench drive it."""

from __future__ import annotations

import shutil
from pathlib import Path


def headless_chromium(download_dir: Path | None = None, size: str = "1200,760"):
    """A Selenium Chrome driver on /usr/bin/chromium, headless, WebGL on the CPU, browser console logged.

    RuntimeError when chromium or chromedriver is missing (`make setup` installs both)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        raise RuntimeError("chromium and chromium-driver are not installed: run `make setup`")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={size}"):
        options.add_argument(flag)
    options.add_argument("--enable-unsafe-swiftshader")  # WebGL on the CPU: these machines have no GPU
    if download_dir is not None:
        options.add_experimental_option("prefs", {"download.default_directory": str(download_dir)})
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=options)


def page_state(browser, key: str):
    """A field of the page's window.shapesenseView (view/static/view.js), or None before it exists."""
    return browser.execute_script(f"return window.shapesenseView && window.shapesenseView.{key};")
