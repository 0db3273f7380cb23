// The viewer in a real headless Chromium against a running server (`fip-bridge demo`):
// loads without console errors, connects, renders a moving body, lists the six sites as
// streaming, and Calibrate / Yaw reset / Apply measurements / Assign sensors reach the server
// and come back.
//
//   VIEWER_URL=http://127.0.0.1:PORT/ node --test viewer.test.mjs
// Optional: CHROMIUM (default /usr/bin/chromium), ARTIFACTS (default ./artifacts).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { mkdtempSync, mkdirSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

const URL_ = process.env.VIEWER_URL;
const ARTIFACTS = process.env.ARTIFACTS || new URL('./artifacts/', import.meta.url).pathname;
const SITES = ['left_forearm', 'right_forearm', 'left_shank', 'right_shank', 'head', 'pelvis'];
const ARGS = [
  '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
];

test('viewer against a live server', { timeout: 120_000 }, async (t) => {
  assert.ok(URL_, 'set VIEWER_URL to the server, e.g. http://127.0.0.1:8765/');
  mkdirSync(ARTIFACTS, { recursive: true });
  const profile = mkdtempSync(join(tmpdir(), 'fip-viewer-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true, args: ARGS, viewport: { width: 1280, height: 760 },
  });
  const problems = [];
  try {
    const page = context.pages()[0] || await context.newPage();
    page.on('console', (m) => { if (m.type() === 'error') problems.push(`console: ${m.text()}`); });
    page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
    page.on('requestfailed', (r) => problems.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));
    page.on('response', (r) => { if (r.status() >= 400) problems.push(`HTTP ${r.status()}: ${r.url()}`); });

    await t.test('loads and connects', async () => {
      await page.goto(URL_, { waitUntil: 'load' });
      await page.waitForSelector('#conn[data-state="open"]', { timeout: 30_000 });
      await page.waitForSelector('.performer', { timeout: 15_000 });
    });

    const panel = page.locator('.performer').first();
    await t.test('all six sites streaming', async () => {
      // All six at once, from one status message.
      await page.waitForFunction((sites) => {
        const rows = document.querySelector('.performer').querySelectorAll('tr.site[data-state="streaming"]');
        return sites.every((s) => [...rows].some((r) => r.dataset.site === s));
      }, SITES, { timeout: 30_000 });
      assert.equal(await panel.locator('tr.site').count(), 6);
      const fps = Number(await panel.locator('b.fps').textContent());
      assert.ok(fps > 0, `status fps ${fps}`);
    });

    await t.test('rendered pixels change', async () => {
      const canvas = page.locator('#scene canvas');
      await page.waitForFunction(() => window.fipViewer.state.stats.frames > 30, null, { timeout: 20_000 });
      const a = await canvas.screenshot();
      await page.waitForTimeout(700);
      const b = await canvas.screenshot();
      // A uniform canvas compresses to almost nothing; a lit scene with a body does not.
      assert.ok(a.length > 20_000, `canvas screenshot only ${a.length} bytes: blank?`);
      // PNG encoding is deterministic, so different bytes mean different pixels.
      assert.notDeepEqual(a, b, 'two screenshots 0.7 s apart are identical');
    });

    await t.test('Calibrate reaches the server', async () => {
      const state = panel.locator('.calib-state');
      const before = Number(await state.getAttribute('data-events'));
      await panel.locator('button.calibrate').click();
      await page.waitForFunction(
        ([el, n]) => Number(el.dataset.events) > n, [await state.elementHandle(), before],
        { timeout: 15_000 });
      const s = await state.getAttribute('data-state');
      assert.ok(['countdown', 'holding', 'done', 'failed'].includes(s), `calibration state ${s}`);
      await page.waitForTimeout(1200);                 // mid-countdown, for the screenshot
      writeFileSync(join(ARTIFACTS, 'viewer.png'), await page.screenshot());
    });

    await t.test('Yaw reset is acknowledged', async () => {
      await panel.locator('button.yaw-reset').click();
      await page.locator('#log li', { hasText: 'yaw reset: ok' }).waitFor({ timeout: 10_000 });
    });

    await t.test('Apply measurements is acknowledged', async () => {
      const height = panel.locator('input[name="height"]');
      const value = (Number(await height.inputValue()) + 0.01).toFixed(3);
      await height.fill(value);
      await panel.locator('form.measurements button[type="submit"]').click();
      await panel.locator('form.measurements .msg', { hasText: 'applied' }).waitFor({ timeout: 10_000 });
    });

    await t.test('Assign sensors reaches the server', async () => {
      // The demo's sensors are all placed, so the server answers at once that there is
      // nothing to assign; the steps of a real assignment are tested in tests/test_assign.py.
      await panel.locator('button.assign').click();
      const st = panel.locator('.assign-state[data-state="done"]');
      await st.waitFor({ timeout: 15_000 });
      assert.match(await st.textContent(), /every site has a sensor/);
      await page.locator('#log li', { hasText: 'assign: ok' }).waitFor({ timeout: 10_000 });
    });

    await t.test('no console errors', () => {
      assert.deepEqual(problems, []);
    });
  } finally {
    await context.close();
    rmSync(profile, { recursive: true, force: true });
  }
});
