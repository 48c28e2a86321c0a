// End-to-end test of `odisp label` in a real headless browser (Debian's chromium, driven by
// playwright-core). Run by crates/odisp/tests/label_browser.rs, which starts the server on a
// synthetic folder, passes the URL and a task file, and afterwards checks the XML on disk with the
// Rust reader.
//
//   node tests/e2e/label.mjs URL TASK.json
//
// TASK: { "left": [x0, y0, x1, y1], "dx": true dx, "class_key": "1".."9", "screenshot": path }
// Prints one JSON line with what the page did: the drawn left box, the proposed and final dx.

import { chromium } from 'playwright-core';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';

const [url, taskFile] = process.argv.slice(2);
if (!url || !taskFile) {
  console.error('usage: node tests/e2e/label.mjs URL TASK.json');
  process.exit(2);
}
const task = JSON.parse(readFileSync(taskFile, 'utf8'));
const exe = process.env.CHROMIUM || '/usr/bin/chromium';
const profile = mkdtempSync(join(tmpdir(), 'odisp-e2e-chromium-'));

function fail(msg) {
  throw new Error(msg);
}

const ctx = await chromium.launchPersistentContext(profile, {
  executablePath: exe,
  headless: true,
  viewport: { width: 1500, height: 950 },
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
const result = {};
try {
  const page = ctx.pages()[0] || (await ctx.newPage());
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  await page.goto(url);
  const state = () => page.evaluate(() => window.odisp.state());
  await page.waitForFunction(() => window.odisp && window.odisp.state().id !== null, null, { timeout: 15000 });
  const s0 = await state();
  result.image = s0.id;
  if (s0.objects.length !== 0) fail(`expected an unlabelled image, found ${s0.objects.length} pairs`);

  // draw the left box with the mouse, in draw mode (w)
  const canvas = page.locator('#canvas');
  await canvas.focus();
  await page.keyboard.press('w');
  const r = await canvas.boundingBox();
  const z = s0.zoom;
  const [x0, y0, x1, y1] = task.left;
  await page.mouse.move(r.x + x0 * z, r.y + y0 * z);
  await page.mouse.down();
  await page.mouse.move(r.x + (x0 + x1) / 2 * z, r.y + (y0 + y1) / 2 * z, { steps: 5 });
  await page.mouse.move(r.x + x1 * z, r.y + y1 * z, { steps: 5 });
  await page.mouse.up();

  // the proposal arrives, and the live dx from the server's object-disparity definition
  await page.waitForFunction(() => {
    const s = window.odisp.state();
    return s.objects.length === 1 && s.objects[0].right && s.live;
  }, null, { timeout: 15000 });
  const s1 = await state();
  result.left = s1.objects[0].left;
  result.proposed_dx = s1.live.dx;
  result.true_dx = task.dx;
  if (Math.abs(s1.live.dx - task.dx) > 2) fail(`proposed dx ${s1.live.dx} is more than 2 px from the true ${task.dx}`);
  if (s1.eye !== 'right') fail(`after the proposal the right box should be selected, got ${s1.eye}`);

  // keyboard only from here: nudge the right box 1 px left (dx + 1), then 10 px right and back
  await page.keyboard.press('ArrowLeft');
  await page.keyboard.press('Shift+ArrowRight');
  await page.keyboard.press('Shift+ArrowLeft');
  await page.waitForFunction((want) => {
    const s = window.odisp.state();
    return s.live && Math.abs(s.live.dx - want) < 0.011;
  }, s1.live.dx + 1, { timeout: 10000 });
  // class by number key
  await page.keyboard.press(task.class_key);
  const s2 = await state();
  result.class = s2.objects[0].name;
  result.final_dx = s2.live.dx;
  result.right = s2.objects[0].right;
  if (!s2.dirty) fail('edits did not mark the image unsaved');

  // undo and redo the class change: Ctrl+Z restores the previous class
  const before = s1.objects[0].name;
  if (before !== result.class) {
    await page.keyboard.press('Control+z');
    const su = await state();
    if (su.objects[0].name !== before) fail(`Ctrl+Z did not undo the class change (${su.objects[0].name})`);
    await page.keyboard.press(task.class_key);
  }

  await page.keyboard.press('Control+s');
  await page.waitForFunction(() => !window.odisp.state().dirty, null, { timeout: 10000 });
  await page.screenshot({ path: task.screenshot });

  // Space marks verified; d moves on and autosaves it
  await page.keyboard.press(' ');
  await page.keyboard.press('d');
  await page.waitForFunction((first) => window.odisp.state().id !== first, s0.id, { timeout: 10000 });
  const s3 = await state();
  result.next_image = s3.id;
  const listed = s3.list.find((x) => x.id === s0.id);
  result.first_state = listed && listed.state;
  if (result.first_state !== 'verified') fail(`the first image should be listed verified after Space and d, got ${result.first_state}`);
  if (errors.length) fail(`page errors: ${errors.join('; ')}`);
  console.log(JSON.stringify(result));
} finally {
  await ctx.close();
  rmSync(profile, { recursive: true, force: true });
}
