//! The Rerun sink: batches of samples logged with Rerun's columnar API (`send_columns`), on a
//! `tick` sequence timeline and a `time` duration timeline (the loop's clock), plus wall time.
//! Entity paths are documented in `docs/telemetry.md`.

use crate::flight::{Phase, Sample};
use crate::vehicle::Vehicle;

/// Where a spawned viewer listens, and what the station connects to by default: loopback.
pub const LOOPBACK_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Starts the `rerun` viewer from the PATH, listening on loopback only (port 9876), and returns
/// the address to stream to. A viewer already listening there keeps it (the new one exits).
pub fn spawn_viewer() -> Result<&'static str, String> {
    std::process::Command::new("rerun")
        .args(["--bind", "127.0.0.1", "--port", "9876"])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(|_| LOOPBACK_VIEWER)
        .map_err(|e| {
            format!("cannot start `rerun` ({e}): install the viewer with `cargo install rerun-cli --version ^0.36 --locked` or `pip install rerun-sdk==0.36.*`")
        })
}

/// Samples per batch: 25 ticks, 50 ms at 500 Hz.
pub const BATCH: usize = 25;

// Each batch carries the tick, the loop's time and the wall time once per entity. Related series
// share an entity as instances of one `Scalars` batch (named by a static `SeriesLines`): 17
// entities for the paper's vehicle instead of 48, which is what a chunk costs.

/// How often the 3D scene is logged: every 20 ticks, 25 Hz at 500 Hz.
pub const SCENE_EVERY: u64 = 20;

/// End-effector trail length, in scene frames (2 s).
const TRAIL: usize = 50;

type Extract = fn(&Sample, usize) -> f64;

/// Scalar series logged together under one entity path, one instance each.
struct Group {
    path: String,
    columns: Vec<(Extract, usize)>,
    /// Row-major: `columns.len()` values per tick.
    values: Vec<f64>,
}

/// One arm's geometry for the scene, and the flat index of its first joint.
struct ArmGeometry {
    arm: crate::vehicle::Arm,
    first: usize,
}

/// Logs samples to a Rerun recording stream (a file, or a viewer).
pub struct RerunSink {
    rec: rerun::RecordingStream,
    groups: Vec<Group>,
    ticks: Vec<i64>,
    times: Vec<f64>,
    walls: Vec<f64>,
    arms: Vec<ArmGeometry>,
    trails: Vec<std::collections::VecDeque<[f32; 3]>>,
    last_phase: Option<Phase>,
    failsafe_logged: bool,
    /// Divergence alarms logged so far.
    alarms_logged: u32,
    /// Batches that could not be sent.
    pub errors: u64,
}

fn wall_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl RerunSink {
    /// A sink writing an `.rrd` file, with the metadata as a static text document.
    pub fn to_file(
        path: &std::path::Path,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> Result<Self, String> {
        let rec = rerun::RecordingStreamBuilder::new("pam-station")
            .save(path)
            .map_err(|e| e.to_string())?;
        Ok(Self::new(rec, vehicle, metadata))
    }

    /// A sink streaming to a running viewer at `url` (e.g. `rerun+http://127.0.0.1:9876/proxy`,
    /// the default on loopback).
    pub fn to_viewer(
        url: &str,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> Result<Self, String> {
        let rec = rerun::RecordingStreamBuilder::new("pam-station")
            .connect_grpc_opts(url.to_string())
            .map_err(|e| e.to_string())?;
        Ok(Self::new(rec, vehicle, metadata))
    }

    /// The entity paths of the scalar groups and their series names, in order (for the docs and
    /// the decoding test).
    pub fn scalar_entities(vehicle: &Vehicle) -> Vec<(String, Vec<String>)> {
        Self::layout(vehicle)
            .into_iter()
            .map(|(p, cols)| (p, cols.into_iter().map(|c| c.0).collect()))
            .collect()
    }

    #[allow(clippy::type_complexity)]
    fn layout(vehicle: &Vehicle) -> Vec<(String, Vec<(String, Extract, usize)>)> {
        let mut g: Vec<(String, Vec<(String, Extract, usize)>)> = Vec::new();
        let pair = |a: &str, fa: Extract, b: &str, fb: Extract| {
            vec![(a.to_string(), fa, 0), (b.to_string(), fb, 0)]
        };
        let triple = |fa: Extract, fb: Extract, fc: Extract, k: usize| {
            vec![
                ("reference".to_string(), fa, k),
                ("measured".to_string(), fb, k),
                ("true".to_string(), fc, k),
            ]
        };
        g.push((
            "state/x0".into(),
            triple(|s, _| s.p0_d[0], |s, _| s.p0[0], |s, _| s.true_p0[0], 0),
        ));
        g.push((
            "state/z0".into(),
            triple(|s, _| s.p0_d[2], |s, _| s.p0[2], |s, _| s.true_p0[2], 0),
        ));
        g.push((
            "state/theta0".into(),
            triple(|s, _| s.theta0_d, |s, _| s.theta0, |s, _| s.true_theta0, 0),
        ));
        g.push((
            "state/roll".into(),
            vec![("measured".into(), |s, _| s.roll, 0)],
        ));
        let labels: Vec<String> = vehicle
            .link_indices()
            .map(|(i, j)| Vehicle::link_label(i, j))
            .collect();
        for (k, l) in labels.iter().enumerate() {
            g.push((
                format!("joints/theta_{l}"),
                triple(
                    |s, k| s.theta_d[k],
                    |s, k| s.theta[k],
                    |s, k| s.true_theta[k],
                    k,
                ),
            ));
        }
        for a in 0..vehicle.arms.len().min(crate::vehicle::MAX_ARMS) {
            g.push((
                format!("ee/arm_{}/x", a + 1),
                triple(
                    |s, a| s.ee_d[a][0],
                    |s, a| s.ee[a][0],
                    |s, a| s.true_ee[a][0],
                    a,
                ),
            ));
            g.push((
                format!("ee/arm_{}/z", a + 1),
                triple(
                    |s, a| s.ee_d[a][1],
                    |s, a| s.ee[a][1],
                    |s, a| s.true_ee[a][1],
                    a,
                ),
            ));
        }
        let per_link = |f: Extract, prefix: &str| -> Vec<(String, Extract, usize)> {
            labels
                .iter()
                .enumerate()
                .map(|(k, l)| (format!("{prefix}_{l}"), f, k))
                .collect()
        };
        g.push(("joints/q_reference".into(), per_link(|s, k| s.q_d[k], "q")));
        g.push((
            "inputs/u_t".into(),
            pair("nominal", |s, _| s.u_t_d, "commanded", |s, _| s.u_t),
        ));
        g.push((
            "inputs/u_r".into(),
            pair("nominal", |s, _| s.u_r_d, "commanded", |s, _| s.u_r[1]),
        ));
        g.push((
            "inputs/tau_nominal".into(),
            per_link(|s, k| s.tau_d[k], "tau"),
        ));
        g.push((
            "inputs/motor_command".into(),
            per_link(|s, k| s.motor_cmd[k], "motor"),
        ));
        let rotors = |f: Extract, prefix: &str| -> Vec<(String, Extract, usize)> {
            (0..vehicle.rotors.count())
                .map(|k| (format!("{prefix}_{}", k + 1), f, k))
                .collect()
        };
        g.push(("rotors/thrust".into(), rotors(|s, k| s.thrust[k], "f")));
        g.push(("rotors/speed".into(), rotors(|s, k| s.rotor_speed[k], "w")));
        g.push((
            "saturation".into(),
            ["thrust", "roll", "pitch", "yaw"]
                .iter()
                .enumerate()
                .map(|(a, n)| {
                    (
                        n.to_string(),
                        (|s: &Sample, a: usize| s.saturation.kept[a]) as Extract,
                        a,
                    )
                })
                .collect(),
        ));
        let mut errors: Vec<(String, Extract, usize)> =
            (0..vehicle.arms.len().min(crate::vehicle::MAX_ARMS))
                .map(|a| {
                    (
                        format!("ee_{}", a + 1),
                        (|s: &Sample, a: usize| s.ee_error[a]) as Extract,
                        a,
                    )
                })
                .collect();
        errors.push(("com".into(), |s, _| s.com_error, 0));
        errors.push(("joint".into(), |s, _| s.joint_error, 0));
        g.push(("errors".into(), errors));
        g.push((
            "loop".into(),
            vec![
                ("period_error_us".into(), |s, _| s.period_error_us, 0),
                ("compute_us".into(), |s, _| s.compute_us, 0),
                ("overruns".into(), |s, _| s.overruns as f64, 0),
            ],
        ));
        g.push((
            "links".into(),
            vec![
                ("vtol_age_ms".into(), |s, _| s.vtol_age * 1e3, 0),
                ("arm_age_ms".into(), |s, _| s.arm_age * 1e3, 0),
                ("vtol_errors".into(), |s, _| s.vtol_errors as f64, 0),
                ("arm_errors".into(), |s, _| s.arm_errors as f64, 0),
            ],
        ));
        g.push((
            "thrust_estimate".into(),
            vec![
                ("mass_kg".into(), |s, _| s.thrust_mass, 0),
                ("mass_std_kg".into(), |s, _| s.thrust_mass_std, 0),
                ("correction".into(), |s, _| s.thrust_correction, 0),
            ],
        ));
        g
    }

    fn new(rec: rerun::RecordingStream, vehicle: &Vehicle, metadata: &[(&str, &str)]) -> Self {
        let mut text = format!(
            "# Flight metadata\n\n- **software**: {}\n- **recorded**: {}\n",
            super::SOFTWARE,
            super::record::utc_now()
        );
        for (k, v) in metadata {
            if v.contains('\n') {
                text.push_str(&format!("## {k}\n\n```toml\n{v}\n```\n\n"));
            } else {
                text.push_str(&format!("- **{k}**: {v}\n"));
            }
        }
        let mut errors = 0;
        let mut ok = |r: rerun::RecordingStreamResult<()>| {
            if r.is_err() {
                errors += 1;
            }
        };
        ok(rec.log_static("metadata", &rerun::TextDocument::from_markdown(text)));
        let mut groups = Vec::new();
        for (path, cols) in Self::layout(vehicle) {
            ok(rec.log_static(
                path.as_str(),
                &rerun::SeriesLines::new().with_names(cols.iter().map(|c| c.0.clone())),
            ));
            groups.push(Group {
                values: Vec::with_capacity(BATCH * cols.len()),
                columns: cols.into_iter().map(|c| (c.1, c.2)).collect(),
                path,
            });
        }
        // The scene: NED (x forward/north, y right/east, z down), the ground at z = 0, the
        // VTOL's body and rotor discs fixed in its frame.
        ok(rec.log_static("scene", &rerun::ViewCoordinates::FRD()));
        ok(rec.log_static(
            "scene/ground",
            &rerun::Boxes3D::from_centers_and_half_sizes([(0.0, 0.0, 0.005)], [(3.0, 3.0, 0.005)])
                .with_colors([rerun::Color::from_unmultiplied_rgba(110, 100, 90, 255)])
                .with_fill_mode(rerun::FillMode::Solid),
        ));
        let span = vehicle
            .rotors
            .positions
            .iter()
            .map(|p| p.x.abs().max(p.y.abs()))
            .fold(0.05, f64::max) as f32;
        ok(rec.log_static(
            "scene/vtol/body",
            &rerun::Boxes3D::from_half_sizes([(0.35 * span, 0.35 * span, 0.03)])
                .with_colors([rerun::Color::from_rgb(70, 130, 200)])
                .with_fill_mode(rerun::FillMode::Solid),
        ));
        let disc = 0.4 * span;
        let discs: Vec<Vec<[f32; 3]>> = vehicle
            .rotors
            .positions
            .iter()
            .map(|p| {
                (0..=24)
                    .map(|i| {
                        let a = i as f32 / 24.0 * std::f32::consts::TAU;
                        [
                            p.x as f32 + disc * a.cos(),
                            p.y as f32 + disc * a.sin(),
                            p.z as f32 - 0.03,
                        ]
                    })
                    .collect()
            })
            .collect();
        let frame: Vec<Vec<[f32; 3]>> = vehicle
            .rotors
            .positions
            .iter()
            .map(|p| vec![[0.0, 0.0, 0.0], [p.x as f32, p.y as f32, p.z as f32]])
            .collect();
        ok(rec.log_static(
            "scene/vtol/rotors",
            &rerun::LineStrips3D::new(discs).with_colors([rerun::Color::from_rgb(200, 200, 200)]),
        ));
        ok(rec.log_static(
            "scene/vtol/frame",
            &rerun::LineStrips3D::new(frame)
                .with_radii([0.006])
                .with_colors([rerun::Color::from_rgb(70, 130, 200)]),
        ));
        let mut first = 0;
        let arms: Vec<ArmGeometry> = vehicle
            .arms
            .iter()
            .map(|a| {
                let g = ArmGeometry {
                    arm: a.clone(),
                    first,
                };
                first += a.links.len();
                g
            })
            .collect();
        ok(send_blueprint(&rec));
        Self {
            rec,
            groups,
            ticks: Vec::with_capacity(BATCH),
            times: Vec::with_capacity(BATCH),
            walls: Vec::with_capacity(BATCH),
            trails: (0..arms.len())
                .map(|_| std::collections::VecDeque::with_capacity(TRAIL))
                .collect(),
            arms,
            last_phase: None,
            failsafe_logged: false,
            alarms_logged: 0,
            errors,
        }
    }

    /// The arms' polylines in the world: from P0 and the attitude (roll, pitch) with the
    /// relative joint angles `theta` (body frame), or, for the nominal, from P0 and the absolute
    /// angles `q` with the pitch only.
    fn chains(
        &self,
        p0: [f64; 3],
        roll: f64,
        pitch: f64,
        angles: &[f64],
        absolute: bool,
    ) -> Vec<Vec<[f32; 3]>> {
        use crate::vehicle::MAX_LINKS;
        let r = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let p0 = nalgebra::Vector3::new(p0[0], p0[1], p0[2]);
        self.arms
            .iter()
            .map(|g| {
                let to_world = |p: &[f64; 2]| {
                    let w = p0 + r * nalgebra::Vector3::new(p[0], 0.0, p[1]);
                    [w.x as f32, w.y as f32, w.z as f32]
                };
                let n = g.arm.links.len().min(MAX_LINKS);
                let a = angles.get(g.first..).unwrap_or(&[]);
                // Body-frame angles of the links: the sums of the relative joint angles (θ0 = 0
                // in the body), or the absolute angles less the pitch.
                let mut q = [0.0; MAX_LINKS];
                if absolute {
                    for (q, a) in q.iter_mut().zip(a).take(n) {
                        *q = a - pitch;
                    }
                } else {
                    g.arm.absolute_from_relative(0.0, a, &mut q[..n]);
                }
                let mut pts = [[0.0; 2]; MAX_LINKS + 1];
                let attachment = g.arm.attachment;
                g.arm
                    .joint_positions([0.0, 0.0], 0.0, attachment, &q[..n], &mut pts);
                pts[..=n].iter().map(to_world).collect()
            })
            .collect()
    }

    fn scene(&mut self, s: &Sample) {
        self.rec.set_time_sequence("tick", s.tick as i64);
        self.rec.set_duration_secs("time", s.t);
        self.rec
            .set_timestamp_secs_since_epoch("wall_time", wall_now());
        let q = nalgebra::UnitQuaternion::from_euler_angles(s.roll, s.theta0, 0.0);
        let c = q.coords;
        let mut results = Vec::with_capacity(4);
        results.push(self.rec.log(
            "scene/vtol",
            &rerun::Transform3D::from_translation_rotation(
                [s.p0[0] as f32, s.p0[1] as f32, s.p0[2] as f32],
                rerun::Quaternion::from_xyzw([c.x as f32, c.y as f32, c.z as f32, c.w as f32]),
            ),
        ));
        let n: usize = self.arms.iter().map(|g| g.arm.links.len()).sum();
        let arms = self.chains(s.p0, s.roll, s.theta0, &s.theta[..n], false);
        for (trail, chain) in self.trails.iter_mut().zip(&arms) {
            if trail.len() == TRAIL {
                trail.pop_front();
            }
            if let Some(end) = chain.last() {
                trail.push_back(*end);
            }
        }
        results.push(
            self.rec.log(
                "scene/arms",
                &rerun::LineStrips3D::new(arms)
                    .with_radii([0.01])
                    .with_colors([rerun::Color::from_rgb(230, 130, 40)]),
            ),
        );
        let trails: Vec<Vec<[f32; 3]>> = self
            .trails
            .iter()
            .map(|t| t.iter().copied().collect())
            .collect();
        results.push(
            self.rec.log(
                "scene/ee_trail",
                &rerun::LineStrips3D::new(trails)
                    .with_radii([0.004])
                    .with_colors([rerun::Color::from_rgb(250, 220, 80)]),
            ),
        );
        if s.p0_d.iter().all(|v| v.is_finite()) && s.theta0_d.is_finite() {
            let mut ghost = self.chains(s.p0_d, 0.0, s.theta0_d, &s.q_d[..n], true);
            let span = 0.25;
            let a = crate::vehicle::rotate_xz(s.theta0_d, [-span, 0.0]);
            let b = crate::vehicle::rotate_xz(s.theta0_d, [span, 0.0]);
            ghost.push(vec![
                [
                    (s.p0_d[0] + a[0]) as f32,
                    s.p0_d[1] as f32,
                    (s.p0_d[2] + a[1]) as f32,
                ],
                [
                    (s.p0_d[0] + b[0]) as f32,
                    s.p0_d[1] as f32,
                    (s.p0_d[2] + b[1]) as f32,
                ],
            ]);
            results.push(
                self.rec.log(
                    "scene/ghost",
                    &rerun::LineStrips3D::new(ghost)
                        .with_radii([0.008])
                        .with_colors([rerun::Color::from_unmultiplied_rgba(120, 180, 255, 90)]),
                ),
            );
        } else {
            results.push(self.rec.log("scene/ghost", &rerun::Clear::flat()));
        }
        self.errors += results.iter().filter(|r| r.is_err()).count() as u64;
    }

    /// Adds a sample; sends the batch when it is full.
    pub fn push(&mut self, s: &Sample) {
        if self.last_phase != Some(s.phase) {
            self.text(s, &format!("phase: {}", s.phase), rerun::TextLogLevel::INFO);
            self.last_phase = Some(s.phase);
        }
        if let (Some(f), false) = (s.failsafe, self.failsafe_logged) {
            self.text(
                s,
                &format!("FAILSAFE {} at t = {:.3} s", f.reason.as_str(), f.t),
                rerun::TextLogLevel::ERROR,
            );
            self.failsafe_logged = true;
        }
        if s.alarms > self.alarms_logged {
            self.alarms_logged = s.alarms;
            if let Some(a) = s.alarm {
                self.text(s, &a.banner(), rerun::TextLogLevel::WARN);
            }
        }
        self.ticks.push(s.tick as i64);
        self.times.push(s.t);
        self.walls.push(wall_now());
        for g in &mut self.groups {
            for (f, i) in &g.columns {
                g.values.push(f(s, *i));
            }
        }
        if s.tick.is_multiple_of(SCENE_EVERY) {
            self.scene(s);
        }
        if self.ticks.len() >= BATCH {
            self.send();
        }
    }

    fn text(&mut self, s: &Sample, text: &str, level: &str) {
        self.rec.set_time_sequence("tick", s.tick as i64);
        self.rec.set_duration_secs("time", s.t);
        if self
            .rec
            .log("events", &rerun::TextLog::new(text).with_level(level))
            .is_err()
        {
            self.errors += 1;
        }
    }

    /// Sends what is batched.
    pub fn send(&mut self) {
        if self.ticks.is_empty() {
            return;
        }
        let rows = self.ticks.len();
        for g in &mut self.groups {
            let width = g.columns.len();
            let cols = || -> Result<(), rerun::RecordingStreamError> {
                let index = [
                    rerun::TimeColumn::new_sequence("tick", self.ticks.iter().copied()),
                    rerun::TimeColumn::new_duration_secs("time", self.times.iter().copied()),
                    rerun::TimeColumn::new_timestamp_secs_since_epoch(
                        "wall_time",
                        self.walls.iter().copied(),
                    ),
                ];
                let data = rerun::Scalars::new(g.values.iter().copied())
                    .columns(std::iter::repeat_n(width, rows))
                    .map_err(rerun::RecordingStreamError::from)?;
                self.rec.send_columns(g.path.as_str(), index, data)
            };
            if cols().is_err() {
                self.errors += 1;
            }
            g.values.clear();
        }
        self.ticks.clear();
        self.times.clear();
        self.walls.clear();
    }

    /// Sends the rest and flushes the file.
    pub fn finish(mut self) -> u64 {
        self.send();
        if self.rec.flush_blocking().is_err() {
            self.errors += 1;
        }
        self.errors
    }
}

/// The default layout: the 3D scene and the events on top, then position, attitude and joint
/// plots, then the inputs, the rotors and the errors.
fn send_blueprint(rec: &rerun::RecordingStream) -> rerun::RecordingStreamResult<()> {
    use rerun::blueprint::{
        Blueprint, BlueprintActivation, Horizontal, Spatial3DView, TextLogView, TimeSeriesView,
        Vertical,
    };
    let plot = |name: &str, contents: &[&str]| {
        TimeSeriesView::new(name).with_contents(contents.iter().map(|c| c.to_string()))
    };
    let root = Vertical::new([
        Horizontal::new([
            Spatial3DView::new("Vehicle").with_origin("/scene").into(),
            TextLogView::new("Events").with_origin("/events").into(),
        ])
        .with_column_shares([3.0, 1.0])
        .into(),
        Horizontal::new([
            plot("Position [m]", &["/state/x0", "/state/z0", "/ee/**"]).into(),
            plot("Attitude [rad]", &["/state/theta0", "/state/roll"]).into(),
            plot("Joints [rad]", &["/joints/**"]).into(),
        ])
        .into(),
        Horizontal::new([
            plot("Inputs [N, N m]", &["/inputs/**"]).into(),
            plot("Rotors [N, rad/s]", &["/rotors/**", "/saturation"]).into(),
            plot(
                "Errors [m, rad], loop, links",
                &["/errors", "/loop", "/links"],
            )
            .into(),
        ])
        .into(),
    ])
    .with_row_shares([2.0, 1.0, 1.0]);
    let blueprint = Blueprint::new(root);
    let activation = BlueprintActivation {
        make_active: true,
        make_default: true,
    };
    match blueprint_msgs(&blueprint, activation) {
        Some(msgs) => {
            for m in msgs {
                rec.record_msg(m.clone());
            }
            Ok(())
        }
        None => blueprint.send(rec, activation),
    }
}

/// A sink that keeps what it is sent.
#[derive(Clone, Default)]
struct Capture(std::sync::Arc<std::sync::Mutex<Vec<rerun::log::LogMsg>>>);

impl rerun::sink::LogSink for Capture {
    fn send(&self, msg: rerun::log::LogMsg) {
        if let Ok(mut v) = self.0.lock() {
            v.push(msg);
        }
    }
    fn flush_blocking(
        &self,
        _timeout: std::time::Duration,
    ) -> Result<(), rerun::sink::SinkFlushError> {
        Ok(())
    }
}

/// The blueprint's messages (and its activation), built once per process and sent to every
/// stream as they are.
///
/// `Blueprint::send` builds them in a `.memory()` recording stream whose storage holds that
/// same stream (re_sdk 0.36.3, `log_sink.rs`, `MemorySinkStorage::rec`): the cycle keeps its two
/// threads alive for ever. Built once, that is two threads per process, not two per flight.
fn blueprint_msgs(
    blueprint: &rerun::blueprint::Blueprint,
    activation: rerun::blueprint::BlueprintActivation,
) -> Option<&'static [rerun::log::LogMsg]> {
    static MSGS: std::sync::OnceLock<Option<Vec<rerun::log::LogMsg>>> = std::sync::OnceLock::new();
    MSGS.get_or_init(|| {
        let capture = Capture::default();
        let rec = rerun::RecordingStreamBuilder::new("pam-station")
            .buffered()
            .ok()?;
        rec.set_sink(Box::new(capture.clone()));
        blueprint.send(&rec, activation).ok()?;
        rec.flush_blocking().ok()?;
        drop(rec);
        let mut all = capture.0.lock().ok()?;
        let msgs: Vec<_> = all
            .drain(..)
            .filter(|m| m.store_id().is_blueprint())
            .collect();
        (!msgs.is_empty()).then_some(msgs)
    })
    .as_deref()
}
