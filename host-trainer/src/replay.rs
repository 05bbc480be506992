//! `replay`: an episode written out as a trajectory CSV and pictures a person looks at: the
//! top view and side view of the robot and sphere at key frames (like the paper's Figs. 3 and
//! 5), the action timeline (like Fig. 6), and an interactive 3D page of one or more episodes.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf32;
use plotters::prelude::*;
use policy_core::N_ACTIONS;
use rapier3d::glamx::Quat;
use rapier3d::math::Vector;

use crate::env::{Env, EnvError, Info, Segment, Start};
use crate::cli::{CommandError, ControllerArgs, ScenarioArg, WriteError, write_json};
use crate::page::replay::EpisodeView;
use crate::record::{Frame, record_episode};
use crate::scenario::{Scenario, ScenarioError};
use crate::sim::geometry;

/// Robot outlines drawn in the top and side views.
const KEY_FRAMES: usize = 7;
/// Pixels per metre of the top and side views.
const PIXELS_PER_M: f32 = 1400.0;

/// The trajectory as CSV: time, robot pose and velocities (observation order), sphere
/// position, the action taken from that state, drive speeds and the reward received on arrival.
pub fn trajectory_csv(frames: &[Frame]) -> String {
    let mut out = String::from(
        "time_s,step,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,roll_rad,pitch_rad,yaw_rad,roll_rate_rad_s,pitch_rate_rad_s,yaw_rate_rad_s,\
         sphere_x_m,sphere_y_m,sphere_z_m,action,right_rad_s,left_rad_s,reward,went_over\n",
    );
    for f in frames {
        let _ = write!(out, "{:.3},{}", f.info.time_s, f.info.step);
        for v in &f.observation.to_array()[..12] {
            let _ = write!(out, ",{v:.6}");
        }
        let [sx, sy, sz] = f.info.sphere_position_m;
        let action = f.action.map_or(String::new(), |a| a.index().to_string());
        let _ = writeln!(
            out,
            ",{sx:.6},{sy:.6},{sz:.6},{action},{:.4},{:.4},{:.5},{}",
            f.info.drive_rad_s[0], f.info.drive_rad_s[1], f.reward, f.info.went_over
        );
    }
    out
}

#[derive(Debug, Clone, clap::Args)]
#[command(group = clap::ArgGroup::new("output").required(true).multiple(true).args(["out", "html"]))]
pub struct ReplayArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Segment of the sphere's entry point, or a list (D1,D3,D5): one episode each.
    #[arg(long, value_delimiter = ',', default_value = "D3")]
    pub segment: Vec<Segment>,
    /// Seed of the reset (draws p in the segment) and of the random baseline.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use this p [m] instead of drawing one from the segment.
    #[arg(long)]
    pub entry_p: Option<f32>,
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Output folder for trajectory.csv, top_view.png, side_view.png, actions.png (one folder
    /// per segment inside it when several are listed).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One self-contained HTML page with every episode in 3D: orbit camera, play, timeline.
    #[arg(long)]
    pub html: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Controller(#[from] CommandError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(transparent)]
    NoFont(#[from] crate::picture::NoFont),
    #[error("drawing {path} failed: {message}")]
    Draw { path: String, message: String },
}

pub fn run(args: &ReplayArgs) -> Result<(), ReplayError> {
    let scenario = args.scenario.load()?;
    let mut env = Env::new(scenario.clone())?;
    let factory = args.controller.factory()?;
    let name = args.controller.name();
    let mut views = Vec::new();
    for &segment in &args.segment {
        let mut controller = factory(segment, args.seed);
        let start = args.entry_p.map_or(Start::Segment(segment), Start::EntryP);
        let frames = record_episode(&mut env, controller.as_mut(), args.seed, start);
        let title = format!("{name}, {segment}, p = {:+.3} m", env.entry_p_m());
        if let Some(out) = &args.out {
            let dir = if args.segment.len() > 1 { out.join(segment.to_string()) } else { out.clone() };
            write_episode_files(&dir, &env, &frames, &title)?;
        }
        let last = frames.last().map(|f| f.info);
        println!(
            "{segment}: p = {:+.4} m, {} steps, end {}, went over {}",
            env.entry_p_m(),
            last.map_or(0, |i| i.step),
            last.and_then(|i| i.end).map_or("none (still running)", |end| end.name()),
            last.is_some_and(|i| i.went_over),
        );
        views.push(EpisodeView::new(segment.to_string(), title, env.episode_scenario(), &frames));
    }
    if let Some(path) = &args.html {
        crate::page::replay::write(path, &views).map_err(|source| WriteError { path: path.to_path_buf(), source })?;
        println!("wrote {}", path.display());
    }
    if let Some(out) = &args.out {
        println!("wrote {}", out.display());
    }
    Ok(())
}

/// The pictures and CSV of one episode, and its drawn world (draw.json) when it was randomised.
fn write_episode_files(dir: &Path, env: &Env, frames: &[Frame], title: &str) -> Result<(), ReplayError> {
    write_replay(dir, env.episode_scenario(), frames, title)?;
    if let Some(draw) = env.draw() {
        let path = dir.join("draw.json");
        write_json(&path, draw)?;
        let values: Vec<String> = draw.values.iter().map(|(k, v)| format!("{k} = {v:.4}")).collect();
        println!("drawn world: {}, command latency {} steps", values.join(", "), draw.command_latency_steps);
    }
    Ok(())
}

/// Writes trajectory.csv, top_view.png, side_view.png and actions.png into `dir`.
pub fn write_replay(dir: &Path, scenario: &Scenario, frames: &[Frame], title: &str) -> Result<(), ReplayError> {
    std::fs::create_dir_all(dir).map_err(|source| WriteError { path: dir.to_path_buf(), source })?;
    let csv_path = dir.join("trajectory.csv");
    std::fs::write(&csv_path, trajectory_csv(frames)).map_err(|source| WriteError { path: csv_path.to_path_buf(), source })?;
    crate::picture::register_font()?;
    let outline = RobotOutline::new(scenario);
    draw_view(&dir.join("top_view.png"), scenario, frames, &outline, View::Top, title)?;
    draw_view(&dir.join("side_view.png"), scenario, frames, &outline, View::Side, title)?;
    draw_actions(&dir.join("actions.png"), frames, title)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum View {
    /// World X-Y seen from above.
    Top,
    /// World X-Z seen from the robot's right side.
    Side,
}

/// The robot's outline in its own frame: the footprint rectangle (top view) and the side
/// profile of a track with the body box (side view).
struct RobotOutline {
    footprint: Vec<Vector>,
    side: Vec<Vector>,
    body: Vec<Vector>,
}

impl RobotOutline {
    fn new(scenario: &Scenario) -> Self {
        let r = &scenario.robot;
        let (hl, hw) = (r.track_length_m / 2.0, r.total_width_m() / 2.0);
        let bottom = -r.origin_height_m;
        let footprint = [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw), (hl, hw)].iter().map(|&(x, y)| Vector::new(x, y, bottom)).collect();
        let mut side: Vec<Vector> = geometry::track_profile_xz(r).into_iter().map(|[x, z]| Vector::new(x, 0.0, z)).collect();
        side.push(side[0]);
        let (bl, b0, b1) = (r.belly_length_m / 2.0, bottom + r.belly_gap_m, bottom + r.body_height_m);
        let body = [(bl, b0), (bl, b1), (-bl, b1), (-bl, b0), (bl, b0)].iter().map(|&(x, z)| Vector::new(x, 0.0, z)).collect();
        RobotOutline { footprint, side, body }
    }
}

fn to_world(info: &Info, p: Vector) -> Vector {
    let pose = info.robot;
    let q = Quat::from_euler(rapier3d::glamx::EulerRot::ZYX, pose.yaw_rad, pose.pitch_rad, pose.roll_rad);
    Vector::from_array(pose.position_m) + q * p
}

fn project(view: View, p: Vector) -> (f32, f32) {
    match view {
        View::Top => (p.x, p.y),
        View::Side => (p.x, p.z),
    }
}

fn key_frame_indices(n: usize) -> Vec<usize> {
    if n <= KEY_FRAMES {
        return (0..n).collect();
    }
    (0..KEY_FRAMES).map(|k| k * (n - 1) / (KEY_FRAMES - 1)).collect()
}

fn draw_error(path: &Path, e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Draw { path: path.display().to_string(), message: e.to_string() }
}

fn draw_view(path: &Path, scenario: &Scenario, frames: &[Frame], outline: &RobotOutline, view: View, title: &str) -> Result<(), ReplayError> {
    let keys = key_frame_indices(frames.len());
    let radius = scenario.sphere.radius_m;
    let circle = |centre: [f32; 3]| -> Vec<(f32, f32)> {
        let (cx, cy) = project(view, Vector::from_array(centre));
        (0..=32).map(|i| i as f32 * std::f32::consts::TAU / 32.0).map(|a| (cx + radius * a.cos(), cy + radius * a.sin())).collect()
    };
    let shapes: Vec<Vec<Vec<(f32, f32)>>> = keys
        .iter()
        .map(|&k| {
            let info = &frames[k].info;
            let polys: Vec<&Vec<Vector>> = match view {
                View::Top => vec![&outline.footprint],
                View::Side => vec![&outline.side, &outline.body],
            };
            let mut shapes: Vec<Vec<(f32, f32)>> = polys.iter().map(|poly| poly.iter().map(|&p| project(view, to_world(info, p))).collect()).collect();
            shapes.push(circle(info.sphere_position_m));
            shapes
        })
        .collect();
    let track: Vec<(f32, f32)> = frames.iter().map(|f| project(view, Vector::from_array(f.info.robot.position_m))).collect();
    let sphere_track: Vec<(f32, f32)> = frames.iter().map(|f| project(view, Vector::from_array(f.info.sphere_position_m))).collect();
    let goal_x = scenario.task.goal_x_m;
    let all = shapes.iter().flatten().flatten().chain(track.iter()).copied();
    let (mut x0, mut x1, mut y0, mut y1) = all.fold((goal_x, goal_x, 0.0f32, 0.0f32), |(a, b, c, d), (x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)));
    let pad = 0.05;
    (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let plot_w = ((x1 - x0) * PIXELS_PER_M) as u32;
    let plot_h = ((y1 - y0) * PIXELS_PER_M) as u32;
    let (margin_left, margin_bottom, margin_top) = (70u32, 50u32, 40u32);
    let size = (plot_w + margin_left + 20, plot_h + margin_bottom + margin_top);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_error(path, e))?;
    let caption = match view {
        View::Top => format!("top view (X-Y): {title}"),
        View::Side => format!("side view (X-Z): {title}"),
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(margin_bottom - 10)
        .y_label_area_size(margin_left - 10)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| draw_error(path, e))?;
    let y_name = if view == View::Top { "Y [m]" } else { "Z [m]" };
    chart.configure_mesh().x_desc("X [m]").y_desc(y_name).light_line_style(WHITE).draw().map_err(|e| draw_error(path, e))?;
    draw_reference_lines(&mut chart, view, goal_x, (x0, x1), (y0, y1)).map_err(|e| draw_error(path, e))?;
    let legend_line = |color: RGBAColor| move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2));
    chart.draw_series(LineSeries::new(track, BLUE.mix(0.4))).map_err(|e| draw_error(path, e))?.label("robot path").legend(legend_line(BLUE.mix(0.4)));
    chart.draw_series(LineSeries::new(sphere_track, GREEN.mix(0.5))).map_err(|e| draw_error(path, e))?.label("sphere path").legend(legend_line(GREEN.mix(0.5)));
    for (n, (shape_set, &k)) in shapes.iter().zip(&keys).enumerate() {
        let shade = 0.25 + 0.75 * n as f64 / (keys.len().max(2) - 1) as f64;
        let (robot_shapes, sphere) = shape_set.split_at(shape_set.len() - 1);
        for (i, poly) in robot_shapes.iter().enumerate() {
            let series = chart.draw_series(LineSeries::new(poly.clone(), BLUE.mix(shade).stroke_width(2))).map_err(|e| draw_error(path, e))?;
            if n + 1 == shapes.len() && i == 0 {
                series.label("robot at key steps t (darker: later)").legend(legend_line(BLUE.to_rgba()));
            }
        }
        chart.draw_series(std::iter::once(Polygon::new(sphere[0].clone(), GREEN.mix(0.25 * shade)))).map_err(|e| draw_error(path, e))?;
        let series = chart.draw_series(LineSeries::new(sphere[0].clone(), GREEN.mix(shade).stroke_width(2))).map_err(|e| draw_error(path, e))?;
        if n + 1 == shapes.len() {
            series.label("sphere at the same steps").legend(legend_line(GREEN.to_rgba()));
        }
        let (lx, ly) = project(view, Vector::from_array(frames[k].info.robot.position_m));
        chart
            .draw_series(std::iter::once(Text::new(format!("t={}", frames[k].info.step), (lx, ly), ("sans-serif", 14))))
            .map_err(|e| draw_error(path, e))?;
    }
    crate::picture::draw_legend(&mut chart, SeriesLabelPosition::UpperLeft).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf32, RangedCoordf32>>;
type DrawResult = Result<(), DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>;

fn draw_reference_lines(chart: &mut Chart<'_, '_>, view: View, goal_x: f32, (x0, x1): (f32, f32), (y0, y1): (f32, f32)) -> DrawResult {
    chart
        .draw_series(LineSeries::new([(goal_x, y0), (goal_x, y1)], RED.stroke_width(2)))?
        .label("goal line")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    if view == View::Side {
        chart.draw_series(LineSeries::new([(x0, 0.0), (x1, 0.0)], BLACK.stroke_width(1)))?.label("ground").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    }
    Ok(())
}

fn draw_actions(path: &Path, frames: &[Frame], title: &str) -> Result<(), ReplayError> {
    let steps: Vec<(u32, usize)> = frames.iter().filter_map(|f| f.action.map(|a| (f.info.step, a.index()))).collect();
    let last_step = steps.last().map_or(1, |s| s.0 + 1);
    let root = BitMapBackend::new(path, (1000, 360)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("actions: {title}"), ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0f32..last_step as f32, -0.5f32..(N_ACTIONS as f32 - 0.5))
        .map_err(|e| draw_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("control step")
        .y_desc("action number (ACTION_TABLE)")
        .y_labels(N_ACTIONS)
        .y_label_formatter(&|v| format!("{:.0}", v))
        .draw()
        .map_err(|e| draw_error(path, e))?;
    // A staircase: each action holds for one control step.
    let stairs: Vec<(f32, f32)> = steps.iter().flat_map(|&(s, a)| [(s as f32, a as f32), (s as f32 + 1.0, a as f32)]).collect();
    chart
        .draw_series(LineSeries::new(stairs, BLUE.stroke_width(2)))
        .map_err(|e| draw_error(path, e))?
        .label("action taken at each control step (0: both tracks forward)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    crate::picture::draw_legend(&mut chart, SeriesLabelPosition::UpperLeft).map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))
}
