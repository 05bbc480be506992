"use strict";
// Line and dot plots on a canvas, shared by every page: title, axis labels with units, tick
// labels, a legend and an optional cursor. No library, so a page works offline as one file.

const PLOT_FONT = "12px DejaVu Sans, sans-serif";

/** About `count` round tick values covering [lo, hi]. */
function niceTicks(lo, hi, count) {
    const span = hi - lo || 1;
    const raw = span / count;
    const magnitude = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * magnitude).find((s) => s >= raw);
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return ticks;
}

function formatTick(v) {
    const a = Math.abs(v);
    return a !== 0 && (a < 0.01 || a >= 1e5) ? v.toExponential(1) : String(Number(v.toPrecision(4)));
}

/**
 * Draws `spec` on `canvas`:
 *   { title, xLabel, yLabel, xRange: [lo, hi], yRange: [lo, hi] (optional: from the data),
 *     series: [{ name, x: [..], y: [..], color, width, dots (radius: dots only), markers (radius:
 *     line and dots) }], cursorX }
 * Returns the mapping from data to pixels, for tests and cursors.
 */
function drawPlot(canvas, spec) {
    const ctx = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height;
    const margin = { left: 64, right: 16, top: 28, bottom: 40 };
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, w, h);
    const finite = (v) => v !== null && Number.isFinite(v);
    const allX = spec.series.flatMap((s) => s.x).filter(finite);
    const allY = spec.series.flatMap((s) => s.y).filter(finite);
    const [x0, x1] = spec.xRange || [Math.min(...allX, 0), Math.max(...allX, 1)];
    let [y0, y1] = spec.yRange || [Math.min(...allY), Math.max(...allY)];
    if (!(y1 > y0)) [y0, y1] = [(y0 || 0) - 1, (y0 || 0) + 1];
    // Data ranges get a margin, so the extremes are not drawn on the frame.
    if (!spec.yRange) [y0, y1] = [y0 - 0.05 * (y1 - y0), y1 + 0.05 * (y1 - y0)];
    const px = (x) => margin.left + ((x - x0) / (x1 - x0 || 1)) * (w - margin.left - margin.right);
    const py = (y) => h - margin.bottom - ((Math.min(Math.max(y, y0), y1) - y0) / (y1 - y0)) * (h - margin.top - margin.bottom);
    ctx.font = PLOT_FONT;
    ctx.strokeStyle = "#ddd";
    ctx.fillStyle = "#333";
    ctx.lineWidth = 1;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const t of niceTicks(x0, x1, 8)) {
        ctx.beginPath(); ctx.moveTo(px(t), margin.top); ctx.lineTo(px(t), h - margin.bottom); ctx.stroke();
        ctx.fillText(formatTick(t), px(t), h - margin.bottom + 4);
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const t of niceTicks(y0, y1, 5)) {
        ctx.beginPath(); ctx.moveTo(margin.left, py(t)); ctx.lineTo(w - margin.right, py(t)); ctx.stroke();
        ctx.fillText(formatTick(t), margin.left - 6, py(t));
    }
    ctx.strokeStyle = "#333";
    ctx.strokeRect(margin.left, margin.top, w - margin.left - margin.right, h - margin.top - margin.bottom);
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(spec.xLabel, (margin.left + w - margin.right) / 2, h - 2);
    ctx.save();
    ctx.translate(14, (margin.top + h - margin.bottom) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(spec.yLabel, 0, 0);
    ctx.restore();
    ctx.font = "bold " + PLOT_FONT;
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText(spec.title, margin.left, 6);
    for (const s of spec.series) {
        ctx.strokeStyle = ctx.fillStyle = s.color;
        ctx.lineWidth = s.width || 1.5;
        if (!s.dots) {
            ctx.beginPath();
            let pen = false;
            s.x.forEach((x, i) => {
                if (!finite(s.y[i])) { pen = false; return; }
                if (pen) ctx.lineTo(px(x), py(s.y[i])); else ctx.moveTo(px(x), py(s.y[i]));
                pen = true;
            });
            ctx.stroke();
        }
        const radius = s.dots || s.markers;
        if (radius) s.x.forEach((x, i) => { if (finite(s.y[i])) { ctx.beginPath(); ctx.arc(px(x), py(s.y[i]), radius, 0, 2 * Math.PI); ctx.fill(); } });
    }
    drawLegend(ctx, spec.series, w - margin.right - 8, margin.top + 6);
    if (spec.cursorX !== undefined) {
        ctx.strokeStyle = "#c00";
        ctx.lineWidth = 1;
        ctx.beginPath(); ctx.moveTo(px(spec.cursorX), margin.top); ctx.lineTo(px(spec.cursorX), h - margin.bottom); ctx.stroke();
    }
    return { px, py };
}

/** Legend box at the top right, one swatch per named series. */
function drawLegend(ctx, series, right, top) {
    const named = series.filter((s) => s.name);
    if (!named.length) return;
    ctx.font = PLOT_FONT;
    const width = Math.max(...named.map((s) => ctx.measureText(s.name).width)) + 34;
    ctx.fillStyle = "rgba(255,255,255,0.85)";
    ctx.strokeStyle = "#999";
    ctx.lineWidth = 1;
    ctx.fillRect(right - width, top, width, 18 * named.length + 6);
    ctx.strokeRect(right - width, top, width, 18 * named.length + 6);
    named.forEach((s, i) => {
        const y = top + 12 + 18 * i;
        ctx.fillStyle = ctx.strokeStyle = s.color;
        ctx.lineWidth = s.width || 1.5;
        if (s.dots) { ctx.beginPath(); ctx.arc(right - width + 14, y, 4, 0, 2 * Math.PI); ctx.fill(); }
        else { ctx.beginPath(); ctx.moveTo(right - width + 6, y); ctx.lineTo(right - width + 22, y); ctx.stroke(); }
        ctx.fillStyle = "#333";
        ctx.textAlign = "left";
        ctx.textBaseline = "middle";
        ctx.fillText(s.name, right - width + 28, y);
    });
}

/** Trailing mean over the last `window` values at every index. */
function movingAverage(values, window) {
    let sum = 0;
    return values.map((v, i) => {
        sum += v;
        if (i >= window) sum -= values[i - window];
        return sum / Math.min(i + 1, window);
    });
}

/** The page's data, embedded by the program that wrote it. */
function pageData() {
    return JSON.parse(document.getElementById("page-data").textContent);
}
