"use strict";
// Training progress: the reward curve and the held-out success rate, as far as the run has got.

const data = pageData();
const WINDOW = data.moving_average_episodes;

function showStatus() {
    document.getElementById("title").textContent = data.title;
    const done = data.returns.length;
    const state = data.running ? "running" : "finished";
    const rate = data.wall_s > 0 ? (data.env_steps / data.wall_s).toFixed(0) : "-";
    document.getElementById("status").textContent =
        `${state}: episode ${done} of ${data.total_episodes}, ${data.env_steps} environment steps in ${data.wall_s.toFixed(0)} s (${rate} steps/s)`;
}

function plotReward() {
    const episodes = data.returns.map((_, i) => i + 1);
    drawPlot(document.getElementById("reward"), {
        title: "training reward", xLabel: "episode", yLabel: "episode return",
        xRange: [0, Math.max(data.returns.length, 1)], yRange: [-200, 200],
        series: [
            { name: "return", x: episodes, y: data.returns, color: "#a6c8ec", width: 1 },
            { name: `moving average (${WINDOW} episodes)`, x: episodes, y: movingAverage(data.returns, WINDOW), color: "#1f4e9c", width: 2 },
        ],
    });
}

function plotSuccess() {
    const episodes = data.reached.map((_, i) => i + 1);
    // A judgement that stopped once its network could not make the finalists has, for figures,
    // the best it could still have reached: drawn apart, as dots.
    const complete = data.selections.filter((r) => r.hopeless_after_episodes == null);
    const stopped = data.selections.filter((r) => r.hopeless_after_episodes != null);
    const latest = complete.filter((r) => r.network === "latest");
    const average = complete.filter((r) => r.network === "average");
    drawPlot(document.getElementById("success"), {
        title: "success rate", xLabel: "episode", yLabel: "episodes that reached the goal [%]",
        xRange: [0, Math.max(data.returns.length, 1)], yRange: [0, 100],
        series: [
            { name: `training episodes (moving ${WINDOW})`, x: episodes, y: movingAverage(data.reached.map(Number), WINDOW).map((v) => 100 * v), color: "#999", width: 1 },
            { name: "held-out, worst segment (greedy, over the sphere)", x: latest.map((r) => r.episode), y: latest.map((r) => 100 * r.worst_segment), color: "#cf222e", width: 2, markers: 3 },
            { name: "held-out, all segments", x: latest.map((r) => r.episode), y: latest.map((r) => 100 * r.all_segments), color: "#1a7f37", width: 2, markers: 3 },
            { name: "held-out, worst segment, weight average", x: average.map((r) => r.episode), y: average.map((r) => 100 * r.worst_segment), color: "#bc4c00", width: 1, markers: 3 },
            { name: "held-out, worst segment at most (stopped: not a finalist)", x: stopped.map((r) => r.episode), y: stopped.map((r) => 100 * r.worst_segment), color: "#8250df", dots: 3 },
        ],
    });
}

showStatus();
plotReward();
plotSuccess();
