//! `render_mode="rgb_array"`: a top view of the robot, the sphere and the goal line.

use host_trainer::env::Env;
use plotters::prelude::*;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Metres shown around the start and the goal line, and across the corridor.
const MARGIN_M: f32 = 0.1;

/// The current state seen from above, x to the right: (height, width, 3) RGB bytes.
pub fn top_view(env: &Env, width: u32, height: u32) -> PyResult<Vec<u8>> {
    if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
        return Err(PyValueError::new_err(format!("a frame of {width}x{height} pixels: each side must be 16-4096")));
    }
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    draw(env, &mut pixels, width, height).map_err(|e| PyValueError::new_err(format!("drawing the frame failed: {e}")))?;
    Ok(pixels)
}

fn draw(env: &Env, pixels: &mut [u8], width: u32, height: u32) -> Result<(), Box<dyn std::error::Error>> {
    let scenario = env.episode_scenario();
    let (task, robot) = (&scenario.task, &scenario.robot);
    let info = env.info();
    let x_range = (task.start_x_m - robot.track_length_m / 2.0 - MARGIN_M)..(task.goal_x_m + MARGIN_M);
    let half_y = task.max_abs_y_m + MARGIN_M;
    let root = BitMapBackend::with_buffer(pixels, (width, height)).into_drawing_area();
    root.fill(&RGBColor(236, 232, 222))?;
    let mut chart = ChartBuilder::on(&root).build_cartesian_2d(x_range, -half_y..half_y)?;
    chart.draw_series(LineSeries::new([(task.goal_x_m, -half_y), (task.goal_x_m, half_y)], GREEN.stroke_width(3)))?;
    for y in [-task.max_abs_y_m, task.max_abs_y_m] {
        chart.draw_series(LineSeries::new([(chart.x_range().start, y), (task.goal_x_m, y)], RGBColor(170, 170, 170).stroke_width(1)))?;
    }
    // The footprint: track length by full width, turned by yaw about its centre.
    let [x, y, _] = info.robot.position_m;
    let (sin, cos) = info.robot.yaw_rad.sin_cos();
    let (half_l, half_w) = (robot.track_length_m / 2.0, robot.total_width_m() / 2.0);
    let corner = |along: f32, across: f32| (x + along * cos - across * sin, y + along * sin + across * cos);
    let footprint = vec![corner(half_l, half_w), corner(half_l, -half_w), corner(-half_l, -half_w), corner(-half_l, half_w)];
    chart.draw_series([Polygon::new(footprint, RGBColor(60, 90, 140).mix(0.8).filled())])?;
    chart.draw_series(LineSeries::new([corner(0.0, 0.0), corner(half_l, 0.0)], WHITE.stroke_width(2)))?;
    // The sphere, at its radius in pixels of the x axis.
    let [sx, sy, _] = info.sphere_position_m;
    let metres_per_pixel = (chart.x_range().end - chart.x_range().start) / width as f32;
    let radius_px = (scenario.sphere.radius_m / metres_per_pixel).max(2.0) as i32;
    chart.draw_series([Circle::new((sx, sy), radius_px, RGBColor(200, 90, 40).filled())])?;
    root.present()?;
    Ok(())
}
