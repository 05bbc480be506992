"use strict";
// The 3D replay: the recorded robot pose and sphere position of every control step, drawn with a
// small perspective renderer (painter's order, flat shading) on a 2D canvas.

const data = pageData();
const scene = document.getElementById("scene");
const ctx = scene.getContext("2d");
const ACTION_COLORS = ["#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7", "#9c755f"];
const LIGHT = normalise([0.4, -0.5, 0.8]);
const view = { azimuth: -1.9, elevation: 0.75, distance: 1.1, fovY: 0.8 };
const state = { episode: 0, step: 0, playing: false, speed: 1, carry: 0, lastTime: null };

function normalise(v) { const n = Math.hypot(...v); return v.map((c) => c / n); }
function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }

/** Rotation matrix of Z-Y-X Euler angles (yaw, then pitch, then roll), as the simulation's. */
function rotation(roll, pitch, yaw) {
    const [cr, sr, cp, sp, cy, sy] = [Math.cos(roll), Math.sin(roll), Math.cos(pitch), Math.sin(pitch), Math.cos(yaw), Math.sin(yaw)];
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ];
}
function apply(m, v) { return [dot(m[0], v), dot(m[1], v), dot(m[2], v)]; }

function episode() { return data.episodes[state.episode]; }
function frameCount() { return episode().frames.time_s.length; }

/** The robot's pose at a step: position [m] and rotation. */
function pose(step) {
    const f = episode().frames;
    return { position: [f.x_m[step], f.y_m[step], f.z_m[step]], rotation: rotation(f.roll_rad[step], f.pitch_rad[step], f.yaw_rad[step]) };
}
function toWorld(p, local) { return apply(p.rotation, local).map((c, i) => c + p.position[i]); }

/** The camera orbits the robot's current position. */
function camera() {
    const p = pose(state.step).position;
    const target = [p[0], p[1], 0.03];
    const ce = Math.cos(view.elevation);
    const eye = [target[0] + view.distance * ce * Math.cos(view.azimuth), target[1] + view.distance * ce * Math.sin(view.azimuth), target[2] + view.distance * Math.sin(view.elevation)];
    const forward = normalise(sub(target, eye));
    const right = normalise(cross(forward, [0, 0, 1]));
    const up = cross(right, forward);
    const focal = scene.height / (2 * Math.tan(view.fovY / 2));
    return { eye, forward, right, up, focal };
}

/** Screen pixel and depth of a world point; null behind the camera. */
function project(cam, p) {
    const d = sub(p, cam.eye);
    const depth = dot(d, cam.forward);
    if (depth < 0.02) return null;
    return { x: scene.width / 2 + (cam.focal * dot(d, cam.right)) / depth, y: scene.height / 2 - (cam.focal * dot(d, cam.up)) / depth, depth };
}

/** The faces of a prism: a convex x-z profile extruded from y_min to y_max (robot frame). */
function prismFaces(shape) {
    const ring = (y) => shape.profile_xz.map(([x, z]) => [x, y, z]);
    const [near, far] = [ring(shape.y_min_m), ring(shape.y_max_m)];
    // The profile runs counter-clockwise in the x-z plane: each face's vertices then go round its
    // outward normal (the near cap faces -y, the far cap +y), which culling relies on.
    const faces = [near, far.slice().reverse()];
    for (let i = 0; i < near.length; i++) {
        const j = (i + 1) % near.length;
        faces.push([near[i], far[i], far[j], near[j]]);
    }
    return faces;
}

function shade(hex, light) {
    const c = [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
    const k = 0.45 + 0.55 * Math.max(0, light);
    return `rgb(${c.map((v) => Math.round(v * k)).join(",")})`;
}

function drawLine(cam, a, b, color, width) {
    const [pa, pb] = [project(cam, a), project(cam, b)];
    if (!pa || !pb) return;
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    ctx.beginPath(); ctx.moveTo(pa.x, pa.y); ctx.lineTo(pb.x, pb.y); ctx.stroke();
}

function drawPath(cam, points, color) {
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    let pen = false;
    for (const p of points) {
        const s = project(cam, p);
        if (!s) { pen = false; continue; }
        if (pen) ctx.lineTo(s.x, s.y); else ctx.moveTo(s.x, s.y);
        pen = true;
    }
    ctx.stroke();
}

function drawGround(cam) {
    const g = episode().geometry;
    const f = episode().frames;
    const xs = f.x_m.concat(f.sphere_x_m, [g.goal_x_m]);
    const [x0, x1] = [Math.floor((Math.min(...xs) - 0.3) * 10) / 10, Math.ceil((Math.max(...xs) + 0.3) * 10) / 10];
    const ys = f.y_m.concat(f.sphere_y_m);
    const [y0, y1] = [Math.min(-0.5, Math.floor((Math.min(...ys) - 0.3) * 10) / 10), Math.max(0.5, Math.ceil((Math.max(...ys) + 0.3) * 10) / 10)];
    for (let x = x0; x <= x1 + 1e-6; x += 0.1) drawLine(cam, [x, y0, 0], [x, y1, 0], "#d8d8d8", 1);
    for (let y = y0; y <= y1 + 1e-6; y += 0.1) drawLine(cam, [x0, y, 0], [x1, y, 0], "#d8d8d8", 1);
    drawLine(cam, [g.goal_x_m, y0, 0], [g.goal_x_m, y1, 0], "#d00000", 3);
}

/** Robot faces and the sphere, farthest first. */
function drawBodies(cam) {
    const g = episode().geometry;
    const p = pose(state.step);
    const items = [];
    for (const shape of g.shapes) {
        for (const face of prismFaces(shape)) {
            const world = face.map((v) => toWorld(p, v));
            const normal = normalise(cross(sub(world[1], world[0]), sub(world[2], world[0])));
            const centre = world.reduce((a, v) => a.map((c, i) => c + v[i] / world.length), [0, 0, 0]);
            if (dot(normal, sub(cam.eye, centre)) <= 0) continue;
            const screen = world.map((v) => project(cam, v));
            if (screen.some((s) => !s)) continue;
            items.push({ depth: dot(sub(centre, cam.eye), cam.forward), draw: () => {
                ctx.fillStyle = shade(shape.color, dot(normal, LIGHT));
                ctx.strokeStyle = "rgba(0,0,0,0.25)";
                ctx.lineWidth = 1;
                ctx.beginPath();
                screen.forEach((s, i) => (i ? ctx.lineTo(s.x, s.y) : ctx.moveTo(s.x, s.y)));
                ctx.closePath(); ctx.fill(); ctx.stroke();
            } });
        }
    }
    const f = episode().frames;
    const centre = [f.sphere_x_m[state.step], f.sphere_y_m[state.step], f.sphere_z_m[state.step]];
    const s = project(cam, centre);
    if (s) {
        items.push({ depth: s.depth, draw: () => {
            const r = (cam.focal * g.sphere_radius_m) / s.depth;
            const gradient = ctx.createRadialGradient(s.x - r / 3, s.y - r / 3, r / 8, s.x, s.y, r);
            gradient.addColorStop(0, "#9be29b"); gradient.addColorStop(1, "#2e7d32");
            ctx.fillStyle = gradient;
            ctx.beginPath(); ctx.arc(s.x, s.y, r, 0, 2 * Math.PI); ctx.fill();
        } });
    }
    items.sort((a, b) => b.depth - a.depth).forEach((item) => item.draw());
}

function drawScene() {
    const cam = camera();
    ctx.fillStyle = "#f7f7f4";
    ctx.fillRect(0, 0, scene.width, scene.height);
    drawGround(cam);
    const f = episode().frames;
    const upTo = (xs, ys, zs) => xs.slice(0, state.step + 1).map((x, i) => [x, ys[i], zs[i]]);
    drawPath(cam, upTo(f.sphere_x_m, f.sphere_y_m, f.sphere_z_m).map(([x, y]) => [x, y, 0.001]), "rgba(46,125,50,0.6)");
    drawPath(cam, upTo(f.x_m, f.y_m, f.z_m).map(([x, y]) => [x, y, 0.001]), "rgba(33,90,200,0.6)");
    drawBodies(cam);
}

function drawActions() {
    const canvas = document.getElementById("actions");
    const c = canvas.getContext("2d");
    const f = episode().frames;
    const n = frameCount();
    const [left, top, height] = [64, 6, 26];
    const cell = (canvas.width - left - 16) / Math.max(n, 1);
    c.fillStyle = "#fff"; c.fillRect(0, 0, canvas.width, canvas.height);
    c.font = PLOT_FONT; c.fillStyle = "#333"; c.textBaseline = "middle"; c.textAlign = "right";
    c.fillText("action", left - 6, top + height / 2);
    f.action.forEach((a, i) => {
        if (a === null) return;
        c.fillStyle = ACTION_COLORS[a];
        c.fillRect(left + i * cell, top, Math.ceil(cell), height);
    });
    const overAt = f.went_over.indexOf(true);
    if (overAt >= 0) {
        c.fillStyle = "#1a7f37"; c.textAlign = "left";
        c.fillRect(left + overAt * cell, top - 4, 2, height + 8);
    }
    c.strokeStyle = "#c00"; c.lineWidth = 2;
    c.strokeRect(left + state.step * cell, top - 2, Math.max(cell, 2), height + 4);
    c.textAlign = "left"; c.textBaseline = "top";
    let [x, y] = [left, top + height + 10];
    data.actions.forEach(([right, leftSpeed], a) => {
        const label = `${a}: R ${right} L ${leftSpeed} rad/s`;
        const width = c.measureText(label).width + 24;
        if (x + width > canvas.width - 16) [x, y] = [left, y + 18];
        c.fillStyle = ACTION_COLORS[a]; c.fillRect(x, y + 1, 10, 10);
        c.fillStyle = "#333"; c.fillText(label, x + 13, y);
        x += width;
    });
}

function drawTimeSeries() {
    const f = episode().frames;
    const t = f.time_s[state.step];
    drawPlot(document.getElementById("reward"), {
        title: "reward per control step", xLabel: "time [s]", yLabel: "reward", cursorX: t,
        xRange: [0, f.time_s[f.time_s.length - 1] || 1],
        series: [{ name: "reward", x: f.time_s, y: f.reward, color: "#4e79a7" }],
    });
    const deg = (v) => v.map((r) => (r * 180) / Math.PI);
    drawPlot(document.getElementById("attitude"), {
        title: "attitude", xLabel: "time [s]", yLabel: "angle [deg]", cursorX: t,
        xRange: [0, f.time_s[f.time_s.length - 1] || 1],
        series: [
            { name: "pitch", x: f.time_s, y: deg(f.pitch_rad), color: "#e15759" },
            { name: "roll", x: f.time_s, y: deg(f.roll_rad), color: "#59a14f" },
        ],
    });
}

function showReadout() {
    const f = episode().frames;
    const i = state.step;
    document.getElementById("frame").textContent = `step ${i} / ${frameCount() - 1}, t = ${f.time_s[i].toFixed(1)} s`;
    const deg = (r) => ((r * 180) / Math.PI).toFixed(1);
    document.getElementById("readout").textContent =
        `robot x ${f.x_m[i].toFixed(4)} m, y ${f.y_m[i].toFixed(4)} m, z ${f.z_m[i].toFixed(4)} m, ` +
        `roll ${deg(f.roll_rad[i])} deg, pitch ${deg(f.pitch_rad[i])} deg, yaw ${deg(f.yaw_rad[i])} deg; ` +
        `sphere x ${f.sphere_x_m[i].toFixed(4)} m, y ${f.sphere_y_m[i].toFixed(4)} m` +
        (f.went_over[i] ? "; went over" : "");
    document.getElementById("scrub").value = i;
}

function render() {
    drawScene();
    drawActions();
    drawTimeSeries();
    showReadout();
}

function selectEpisode(index) {
    state.episode = index;
    state.step = 0;
    const e = episode();
    document.getElementById("episode").value = index;
    document.getElementById("title").textContent = e.title;
    const outcome = document.getElementById("outcome");
    outcome.textContent = e.outcome;
    outcome.className = "outcome " + e.outcome_class;
    document.getElementById("scrub").max = frameCount() - 1;
    render();
}

function setPlaying(on) {
    state.playing = on;
    state.lastTime = null;
    document.getElementById("play").textContent = on ? "Pause" : "Play";
    if (on && state.step >= frameCount() - 1) state.step = 0;
    if (on) requestAnimationFrame(tick);
}

/** Advances one control step per recorded step duration, times the speed. */
function tick(now) {
    if (!state.playing) return;
    if (state.lastTime !== null) {
        const f = episode().frames;
        const stepS = f.time_s.length > 1 ? f.time_s[1] - f.time_s[0] : 0.1;
        state.carry += ((now - state.lastTime) / 1000) * state.speed / stepS;
        const advance = Math.floor(state.carry);
        state.carry -= advance;
        if (advance > 0) {
            state.step = Math.min(state.step + advance, frameCount() - 1);
            render();
        }
        if (state.step >= frameCount() - 1) { setPlaying(false); return; }
    }
    state.lastTime = now;
    requestAnimationFrame(tick);
}

function bindControls() {
    const select = document.getElementById("episode");
    data.episodes.forEach((e, i) => select.add(new Option(e.title, i)));
    select.addEventListener("change", () => selectEpisode(Number(select.value)));
    document.getElementById("play").addEventListener("click", () => setPlaying(!state.playing));
    document.getElementById("speed").addEventListener("change", (e) => { state.speed = Number(e.target.value); });
    document.getElementById("scrub").addEventListener("input", (e) => { state.step = Number(e.target.value); render(); });
    document.addEventListener("keydown", (e) => {
        if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
        if (e.key === "ArrowRight") { state.step = Math.min(state.step + 1, frameCount() - 1); render(); }
        if (e.key === "ArrowLeft") { state.step = Math.max(state.step - 1, 0); render(); }
    });
    let drag = null;
    scene.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY }; });
    window.addEventListener("mouseup", () => { drag = null; });
    window.addEventListener("mousemove", (e) => {
        if (!drag) return;
        view.azimuth -= (e.clientX - drag.x) * 0.01;
        view.elevation = Math.min(1.5, Math.max(0.05, view.elevation + (e.clientY - drag.y) * 0.01));
        drag = { x: e.clientX, y: e.clientY };
        drawScene();
    });
    scene.addEventListener("wheel", (e) => {
        e.preventDefault();
        view.distance = Math.min(5, Math.max(0.2, view.distance * Math.exp(e.deltaY * 0.001)));
        drawScene();
    }, { passive: false });
}

bindControls();
const fromHash = data.episodes.findIndex((e) => "#" + e.id === location.hash);
selectEpisode(Math.max(fromHash, 0));

// For tests and the console: the current step, and where a world point is drawn.
window.crawlerReplay = {
    state: () => ({ episode: state.episode, step: state.step, playing: state.playing, frames: frameCount() }),
    setView: (azimuth, elevation, distance) => { Object.assign(view, { azimuth, elevation, distance }); drawScene(); },
    seek: (step) => { state.step = step; render(); },
    projectWorld: (worldPoint) => { const s = project(camera(), worldPoint); return s && [s.x, s.y]; },
};
