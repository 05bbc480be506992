// The pages host-trainer writes, loaded from disk in headless Chromium (Debian's), checked for what
// they draw. Inputs come from scripts/ci/70-pages.sh (PAGES_DIR); a missing input fails the test.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { readFileSync, existsSync, mkdirSync } from "node:fs";
import { join, resolve } from "node:path";
import { pathToFileURL } from "node:url";
import { chromium } from "playwright-core";

const PAGES_DIR = resolve(process.env.PAGES_DIR || "../../target/reports/pages");
const SHOTS_DIR = resolve(process.env.SHOTS_DIR || "../../target/reports");
// As the machine's notes say: without the background-networking flags Chromium keeps dialling out.
const CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync"];

let browser;
before(async () => {
    browser = await chromium.launch({ executablePath: process.env.CHROMIUM || "/usr/bin/chromium", args: CHROMIUM_ARGS });
    mkdirSync(SHOTS_DIR, { recursive: true });
});
after(async () => { await browser?.close(); });

function input(name) {
    const path = join(PAGES_DIR, name);
    assert.ok(existsSync(path), `missing input ${path}: run scripts/ci/70-pages.sh`);
    return path;
}

/** A page opened from disk, with every console error and uncaught exception collected. */
async function open(path, hash = "") {
    const page = await browser.newPage({ viewport: { width: 1040, height: 1400 } });
    const errors = [];
    page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
    page.on("pageerror", (e) => errors.push(String(e)));
    await page.goto(pathToFileURL(path).href + hash);
    return { page, errors };
}

/** The trajectory CSV as rows of numbers by column name. */
function readTrajectory(path) {
    const [header, ...lines] = readFileSync(path, "utf8").trim().split("\n");
    const names = header.split(",");
    return lines.map((line) => Object.fromEntries(line.split(",").map((v, i) => [names[i], Number(v)])));
}

/** Pixels of `canvasId` not of the background, and the centroid of those matching `isColour`. */
async function canvasStats(page, canvasId, isColourSource) {
    return page.evaluate(([id, source]) => {
        const canvas = document.getElementById(id);
        const { data, width, height } = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height);
        const isColour = new Function("r", "g", "b", source);
        let [n, sx, sy, painted] = [0, 0, 0, 0];
        const [br, bg, bb] = [data[0], data[1], data[2]];
        for (let y = 0; y < height; y++) for (let x = 0; x < width; x++) {
            const i = 4 * (y * width + x);
            const [r, g, b] = [data[i], data[i + 1], data[i + 2]];
            if (r !== br || g !== bg || b !== bb) painted++;
            if (isColour(r, g, b)) { n++; sx += x; sy += y; }
        }
        return { painted, matching: n, centroid: n ? [sx / n, sy / n] : null };
    }, [canvasId, isColourSource]);
}

// The body is orange (#e07b24), flat-shaded: red well above blue, green between.
const BODY_COLOUR = "return r > 90 && r - b > 70 && g > b + 10 && r > g + 25;";

test("replay page: plays, scrubs, and draws the robot where the trajectory says", async () => {
    const rows = readTrajectory(join(input("replay/D3"), "trajectory.csv"));
    const { page, errors } = await open(input("replay.html"), "#D3");
    const state = () => page.evaluate(() => window.crawlerReplay.state());
    const options = await page.$$eval("#episode option", (o) => o.map((x) => x.textContent));
    assert.equal(options.length, 2, `episodes on the page: ${options}`);
    const first = await state();
    assert.equal(first.episode, 1, "#D3 opens the D3 episode");
    assert.equal(first.frames, rows.length, "one frame per trajectory row");

    await page.click("#play");
    await page.waitForTimeout(800);
    const a = await state();
    await page.waitForTimeout(800);
    const b = await state();
    assert.ok(a.playing && a.step > 0 && b.step > a.step, `the frame counter advances while playing (${a.step} -> ${b.step})`);
    await page.click("#play");
    const paused = await state();
    assert.equal(paused.playing, false, "pause stops it");
    // Read while paused: during playback the counter may already show the next frame.
    const counter = await page.textContent("#frame");
    assert.match(counter, new RegExp(`^step ${paused.step} / ${rows.length - 1}`), counter);

    // From above, the body's drawn pixels sit where the trajectory's robot position projects.
    await page.evaluate(() => window.crawlerReplay.setView(-Math.PI / 2, 1.45, 1.0));
    for (const step of [0, Math.floor(rows.length / 2), rows.length - 1]) {
        await page.evaluate((s) => window.crawlerReplay.seek(s), step);
        const row = rows[step];
        const readout = await page.textContent("#readout");
        const shown = readout.match(/robot x (-?[\d.]+) m, y (-?[\d.]+) m, z (-?[\d.]+) m/).slice(1).map(Number);
        assert.deepEqual(shown.map((v, i) => Math.abs(v - [row.x_m, row.y_m, row.z_m][i]) < 1e-4), [true, true, true], `step ${step}: readout ${shown} vs csv ${row.x_m},${row.y_m},${row.z_m}`);
        const expected = await page.evaluate((p) => window.crawlerReplay.projectWorld(p), [row.x_m, row.y_m, row.z_m]);
        const body = await canvasStats(page, "scene", BODY_COLOUR);
        assert.ok(body.matching > 200, `step ${step}: body pixels drawn (${body.matching})`);
        const off = Math.hypot(body.centroid[0] - expected[0], body.centroid[1] - expected[1]);
        assert.ok(off < 15, `step ${step}: body drawn at ${body.centroid.map(Math.round)}, trajectory projects to ${expected.map(Math.round)} (${off.toFixed(1)} px apart)`);
    }
    for (const id of ["actions", "reward", "attitude"]) {
        assert.ok((await canvasStats(page, id, "return false;")).painted > 2000, `${id} strip/plot drawn`);
    }
    await page.evaluate(() => window.crawlerReplay.setView(-1.9, 0.75, 1.1));
    await page.evaluate((s) => window.crawlerReplay.seek(s), Math.floor(rows.length / 2));
    await page.screenshot({ path: join(SHOTS_DIR, "page-replay.png"), fullPage: true });
    assert.deepEqual(errors, [], "no console errors");
    await page.close();
});

test("eval page: every segment's rates, the outcome plots, links that open their replay", async () => {
    const report = JSON.parse(readFileSync(input("eval.json"), "utf8"));
    const { page, errors } = await open(input("eval.html"));
    const rows = await page.$$eval("#segments tbody tr", (trs) => trs.map((tr) => [...tr.cells].map((c) => c.textContent)));
    assert.equal(rows.length, 5);
    rows.forEach((cells, i) => {
        const s = report.segments[i];
        assert.equal(cells[0], s.segment);
        assert.equal(cells[3], `${((100 * s.reached) / s.episodes).toFixed(1)}%`, `${s.segment} reached`);
        assert.equal(cells[4], `${((100 * s.went_over) / s.episodes).toFixed(1)}%`, `${s.segment} went over`);
    });
    for (const id of ["rates", "episodes"]) {
        assert.ok((await canvasStats(page, id, "return false;")).painted > 5000, `${id} plot drawn`);
    }
    await page.screenshot({ path: join(SHOTS_DIR, "page-eval.png"), fullPage: true });
    const link = await page.$("#segments tbody a");
    assert.ok(link, "at least one replay link");
    const href = await link.getAttribute("href");
    await link.click();
    await page.waitForLoadState("load");
    assert.ok(page.url().endsWith(href), `${page.url()} opened`);
    const opened = await page.evaluate(() => ({ state: window.crawlerReplay.state(), title: document.getElementById("title").textContent }));
    const id = href.split("#")[1];
    assert.ok(opened.title.includes(`${id.split("-")[0]} episode ${id.split("-")[1]}`), `link ${href} opened "${opened.title}"`);
    assert.deepEqual(errors, [], "no console errors");
    await page.close();
});

test("training page: reward curve and held-out success of a finished run", async () => {
    const { page, errors } = await open(input("train/training.html"));
    const status = await page.textContent("#status");
    assert.match(status, /^finished: episode (\d+) of \1,/, status);
    const selections = (await page.evaluate(() => pageData().selections)).length;
    assert.ok(selections >= 1, "held-out selections plotted");
    const refresh = await page.$("meta[http-equiv=refresh]");
    assert.equal(refresh, null, "a finished run's page no longer reloads");
    for (const id of ["reward", "success"]) {
        assert.ok((await canvasStats(page, id, "return false;")).painted > 5000, `${id} plot drawn`);
    }
    await page.screenshot({ path: join(SHOTS_DIR, "page-training.png"), fullPage: true });
    assert.deepEqual(errors, [], "no console errors");
    await page.close();
});
