//! Live plots while flying: the reference against the measurement, the end-effector error, the
//! inputs and the rotors' saturation, over a sliding window of the telemetry the session keeps.

use super::session::Session;
use egui::{Color32, Ui};
use egui_plot::{HLine, Line, PlotPoints};
use pam_station::flight::Sample;
use pam_station::vehicle::Vehicle;

/// Most points drawn per line: the frame time stays flat whatever the window.
const MAX_POINTS: usize = 600;

pub struct LivePlots {
    /// Sliding window [s].
    pub window: f64,
    pub paused: bool,
    /// The window as it was when paused.
    frozen: Vec<Sample>,
    /// Samples in the window last drawn (for the status line and tests).
    pub shown: usize,
}

impl Default for LivePlots {
    fn default() -> Self {
        Self {
            window: 10.0,
            paused: false,
            frozen: Vec::new(),
            shown: 0,
        }
    }
}

fn window_of(session: &Session, window: f64) -> Vec<Sample> {
    let Some(last) = session.history.back() else {
        return Vec::new();
    };
    let from = last.t - window;
    let start = session.history.partition_point(|s| s.t < from);
    let n = session.history.len() - start;
    let step = (n / MAX_POINTS).max(1);
    session
        .history
        .range(start..)
        .step_by(step)
        .copied()
        .collect()
}

fn line(name: &str, data: &[Sample], f: impl Fn(&Sample) -> f64) -> Line<'static> {
    let pts: Vec<[f64; 2]> = data
        .iter()
        .map(|s| [s.t, f(s)])
        .filter(|p| p[1].is_finite())
        .collect();
    Line::new(name.to_string(), PlotPoints::from(pts))
}

pub fn live_plots_ui(ui: &mut Ui, lp: &mut LivePlots, session: &Session, vehicle: &Vehicle) {
    ui.horizontal(|ui| {
        let l = ui.label("Window [s]");
        ui.add(
            egui::DragValue::new(&mut lp.window)
                .range(1.0..=60.0)
                .suffix(" s"),
        )
        .labelled_by(l.id);
        let label = if lp.paused { "Resume" } else { "Pause" };
        if ui.button(label).clicked() {
            lp.paused = !lp.paused;
            if lp.paused {
                lp.frozen = window_of(session, lp.window);
            }
        }
    });
    let data = if lp.paused {
        lp.frozen.clone()
    } else {
        window_of(session, lp.window)
    };
    lp.shown = data.len();
    match data.last() {
        Some(s) => ui.label(format!(
            "Live: {} samples drawn, latest t = {:.2} s, phase {}{}",
            data.len(),
            s.t,
            s.phase,
            if lp.paused { " (paused)" } else { "" }
        )),
        None => ui.label("Live: no telemetry yet (arm to start the loop)"),
    };
    let n = vehicle.link_count();
    let arms = vehicle.arms.len();
    let r = vehicle.rotors.count();
    let height = ((ui.available_height() - 20.0) / 3.0).clamp(100.0, 240.0);
    let group = ui.scope_id().with("live-time");
    let plot = |id: &str, y: &str| super::time_plot(id, y, height, group).auto_bounds([true, true]);
    ui.columns(2, |cols| {
        plot("live-pos", "position [m]").show(&mut cols[0], |pu| {
            pu.line(line("x0 ref [m]", &data, |s| s.p0_d[0]));
            pu.line(line("x0 [m]", &data, |s| s.p0[0]));
            pu.line(line("z0 ref [m]", &data, |s| s.p0_d[2]));
            pu.line(line("z0 [m]", &data, |s| s.p0[2]));
        });
        plot("live-pitch", "pitch θ0 [deg]").show(&mut cols[1], |pu| {
            pu.line(line("θ0 ref [deg]", &data, |s| s.theta0_d.to_degrees()));
            pu.line(line("θ0 [deg]", &data, |s| s.theta0.to_degrees()));
        });
        plot("live-joints", "joint angle θ [deg]").show(&mut cols[0], |pu| {
            for k in 0..n {
                pu.line(line(&format!("θ_{} ref [deg]", k + 1), &data, move |s| {
                    s.theta_d[k].to_degrees()
                }));
                pu.line(line(&format!("θ_{} [deg]", k + 1), &data, move |s| {
                    s.theta[k].to_degrees()
                }));
            }
        });
        plot("live-ee", "end-effector error [mm]").show(&mut cols[1], |pu| {
            for a in 0..arms.min(pam_station::vehicle::MAX_ARMS) {
                pu.line(line(&format!("EE {} error [mm]", a + 1), &data, move |s| {
                    if s.tracked {
                        s.ee_error[a] * 1e3
                    } else {
                        f64::NAN
                    }
                }));
            }
        });
        plot("live-inputs", "u_t [N], u_r [N m], τ [N m]").show(&mut cols[0], |pu| {
            pu.line(line("u_t nominal [N]", &data, |s| s.u_t_d));
            pu.line(line("u_t [N]", &data, |s| s.u_t));
            pu.line(line("u_r nominal [N m]", &data, |s| s.u_r_d));
            pu.line(line("u_r pitch [N m]", &data, |s| s.u_r[1]));
            for k in 0..n {
                pu.line(line(
                    &format!("τ_{} nominal [N m]", k + 1),
                    &data,
                    move |s| s.tau_d[k],
                ));
            }
        });
        plot("live-rotors", "rotor thrust [N]").show(&mut cols[1], |pu| {
            for k in 0..r {
                pu.line(line(&format!("f_{} [N]", k + 1), &data, move |s| {
                    s.thrust[k]
                }));
            }
            pu.hline(HLine::new("thrust max", vehicle.rotors.thrust_max).color(Color32::RED));
            pu.hline(HLine::new("thrust min", vehicle.rotors.thrust_min).color(Color32::RED));
            pu.line(
                line("saturated (1 = yes)", &data, |s| {
                    if s.saturation.saturated() || s.saturation.any_rotor_at_limit {
                        1.0
                    } else {
                        0.0
                    }
                })
                .color(Color32::from_rgb(230, 60, 60)),
            );
        });
    });
}
