"use strict";
// The evaluation summary: per-segment rates, outcomes against the entry point p, replay links.

const data = pageData();
const OUTCOME_COLORS = { over: "#1a7f37", around: "#d4a72c", failed: "#cf222e" };
const pct = (n, d) => (d ? ((100 * n) / d).toFixed(1) + "%" : "-");
const mm = (m) => (m * 1000).toFixed(1);

function outcomeClass(e) {
    if (e.reached_goal && e.went_over) return "over";
    return e.reached_goal ? "around" : "failed";
}

function fillTable() {
    document.getElementById("title").textContent = data.title;
    document.getElementById("subtitle").textContent = data.subtitle;
    const body = document.querySelector("#segments tbody");
    for (const s of data.segments) {
        const row = body.insertRow();
        const [lo, hi] = data.segment_ranges_m[s.segment];
        const cells = [s.segment, `${mm(lo)} .. ${mm(hi)}`, s.episodes, pct(s.reached, s.episodes), pct(s.went_over, s.episodes),
            s.median_steps_reached === null ? "-" : s.median_steps_reached, s.mean_return.toFixed(1)];
        cells.forEach((c) => { row.insertCell().textContent = c; });
        const links = row.insertCell();
        for (const r of data.replays.filter((r) => r.segment === s.segment)) {
            const a = document.createElement("a");
            a.href = r.href;
            a.textContent = r.label;
            a.className = r.outcome_class;
            links.append(a, " ");
        }
    }
}

/** Reached and went-over shares in equal bins of p. */
function plotRates() {
    const bins = data.p_bins;
    const [lo, hi] = [-data.half_width_m, data.half_width_m];
    const width = (hi - lo) / bins;
    const counts = Array.from({ length: bins }, () => ({ n: 0, reached: 0, over: 0 }));
    for (const e of data.episodes) {
        const b = counts[Math.min(bins - 1, Math.max(0, Math.floor((e.entry_p_m - lo) / width)))];
        b.n += 1; b.reached += e.reached_goal; b.over += e.went_over;
    }
    const centres = counts.map((_, i) => (lo + (i + 0.5) * width) * 1000);
    const share = (k) => counts.map((b) => (b.n ? (100 * b[k]) / b.n : null));
    drawPlot(document.getElementById("rates"), {
        title: "outcome against the entry point p", xLabel: "p [mm]", yLabel: "episodes [%]",
        xRange: [lo * 1000, hi * 1000], yRange: [0, 105],
        series: [
            { name: "reached the goal", x: centres, y: share("reached"), color: "#4e79a7", width: 2 },
            { name: "went over the sphere", x: centres, y: share("over"), color: "#1a7f37", width: 2 },
        ],
    });
}

function plotEpisodes() {
    const series = Object.entries(OUTCOME_COLORS).map(([k, color]) => {
        const mine = data.episodes.filter((e) => outcomeClass(e) === k);
        const name = { over: "reached, over the sphere", around: "reached, round it", failed: "did not reach" }[k] + ` (${mine.length})`;
        return { name, x: mine.map((e) => e.entry_p_m * 1000), y: mine.map((e) => e.steps), color, dots: 3 };
    });
    drawPlot(document.getElementById("episodes"), {
        title: "every episode", xLabel: "p [mm]", yLabel: "episode length [control steps]",
        xRange: [-data.half_width_m * 1000, data.half_width_m * 1000], yRange: [0, data.max_steps],
        series,
    });
}

fillTable();
plotRates();
plotEpisodes();
