//! Click to fly (issue 30): the Fly tab's live side view, the queue of targets a click makes,
//! each planned by the station as `goto` plans it, and the marker that says when the last one
//! is reached.
//!
//! The side view is the flight's x–z plane to scale (x right, up = −z, NED): the vehicle as
//! the telemetry measures it, the nominal's ghost, the queue's targets and the planned poses.
//! A click places an end-effector target (arm 1's tip) there, a Shift-click a base target
//! (P0). Each target is planned from the end of the one before (the first from the hover the
//! flight takes off to), rest to rest, in its shortest duration; a target with no feasible
//! plan is refused at the click, with the split and the binding constraint. With "the armed
//! flight flies the targets", Arm arms the queue's goto flight (planned again by the station,
//! on its model of the vehicle), Take off climbs to the hover, and Go flies the transfers.

use egui::{Color32, Pos2, Rect, RichText, Sense, Stroke, Ui};
use pam_station::flatness::transfer::{self, Split, Target, TransferOptions, DEFAULT_HOVER_Z0};
use pam_station::flatness::SegmentKind;
use pam_station::flight::{Phase, Sample};
use pam_station::station::goto::{
    self as goto, GotoPlan, GotoRequest, Waypoint, REACHED_FOR_S, REACHED_SLOWER_THAN_M_S,
    REACHED_WITHIN_M,
};
use pam_station::vehicle::{rotate_xz, Site, Vehicle, MAX_LINKS};

/// The side view shows at least this much [m]: 3 m of x around the start, the ground to 2 m
/// above it (the wider of the two fits the view, to scale).
const VIEW_WIDTH_M: f64 = 3.0;
const VIEW_HEIGHT_M: f64 = 2.0;

/// The Fly tab's targets and what the armed flight does with them.
#[derive(Debug, Clone)]
pub struct GotoPanel {
    /// What moves for the next end-effector target.
    pub split: Split,
    pub queue: Vec<Waypoint>,
    /// The queue planned from [`GotoPanel::from`] on the station's model of the vehicle.
    pub plan: Option<GotoPlan>,
    /// The last click's refusal, in words.
    pub refusal: Option<String>,
    /// The hover the transfers start from: P0 [m].
    pub from: [f64; 2],
    /// Arm flies the queue (a goto flight) rather than the designer's trajectory.
    pub fly_queue: bool,
    /// The running goto flight's last target (arm 1's end effector [m]) and its arrival.
    pub flying: Option<Arrival>,
    /// The side view as last drawn (for a test's clicks).
    pub view: Option<View>,
}

/// The live arrival at the flown queue's last target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    pub target: [f64; 2],
    /// The end effector's distance to it [m], at the latest sample.
    pub distance: f64,
    /// The distance is the ground truth's (a simulated or HIL vehicle), not the estimate's.
    pub truth: bool,
    /// The estimated end effector's distance [m] (the measured state through the vehicle
    /// file's geometry): what the station believes.
    pub estimate: f64,
    /// Within [`REACHED_WITHIN_M`], slower than [`REACHED_SLOWER_THAN_M_S`], for
    /// [`REACHED_FOR_S`] after the last transfer: once true, it stays.
    pub reached: bool,
}

impl Default for GotoPanel {
    fn default() -> Self {
        Self {
            split: Split::Both,
            queue: Vec::new(),
            plan: None,
            refusal: None,
            from: [0.0, DEFAULT_HOVER_Z0],
            fly_queue: false,
            flying: None,
            view: None,
        }
    }
}

impl GotoPanel {
    /// The station's request for the queue, if there is one.
    pub fn request(&self) -> Option<GotoRequest> {
        (!self.queue.is_empty()).then(|| GotoRequest {
            from: self.from,
            waypoints: self.queue.clone(),
            options: TransferOptions::default(),
            file: None,
        })
    }

    /// Plans the queue on `vehicle` in `site`; a refusal clears the plan and says why.
    pub fn replan(&mut self, vehicle: &Vehicle, site: &Site) {
        self.plan = None;
        if let Some(r) = self.request() {
            match r.plan(vehicle, site) {
                Ok(p) => self.plan = Some(p),
                Err(e) => self.refusal = Some(e.to_string()),
            }
        }
    }

    /// A click at world `(x, z)` [m]: a base target with `base`, else an end-effector target
    /// with the panel's split, appended when the queue with it has a feasible plan; otherwise
    /// refused, the queue unchanged. True when appended.
    pub fn click(&mut self, at: [f64; 2], base: bool, vehicle: &Vehicle, site: &Site) -> bool {
        let waypoint = if base {
            Waypoint {
                target: Target::Base(at),
                split: Split::Base,
            }
        } else {
            Waypoint {
                target: Target::EndEffector(at),
                split: self.split,
            }
        };
        self.queue.push(waypoint);
        self.refusal = None;
        self.replan(vehicle, site);
        if self.plan.is_some() {
            return true;
        }
        self.queue.pop();
        let why = self.refusal.take().unwrap_or_default();
        self.replan(vehicle, site);
        self.refusal = Some(format!("refused at the click: {why}"));
        false
    }

    /// Removes waypoint `i` (0-based) and plans the rest again.
    pub fn remove(&mut self, i: usize, vehicle: &Vehicle, site: &Site) {
        if i < self.queue.len() {
            self.queue.remove(i);
            self.refusal = None;
            self.replan(vehicle, site);
        }
    }

    /// Follows the running flight's samples: the distance of the end effector to the last
    /// target, and whether it is reached ([`goto::arrival`]'s rule, live). `history` oldest
    /// first.
    pub fn follow<'a>(&mut self, history: impl DoubleEndedIterator<Item = &'a Sample>) {
        let Some(a) = &mut self.flying else {
            return;
        };
        let target = a.target;
        let distance = |s: &Sample| {
            let p = end_effector(s);
            (p[0] - target[0]).hypot(p[1] - target[1])
        };
        // The samples since the last transfer, newest first, while in its hold.
        let mut recent = history
            .rev()
            .take_while(|s| s.phase != Phase::Plan(SegmentKind::Transfer));
        let Some(latest) = recent.next() else {
            return;
        };
        a.distance = distance(latest);
        a.truth = latest.true_ee[0].iter().all(|v| v.is_finite());
        a.estimate = (latest.ee[0][0] - target[0]).hypot(latest.ee[0][1] - target[1]);
        if a.reached || latest.phase != Phase::Plan(SegmentKind::Hover) {
            return;
        }
        // Reached: every sample of the last REACHED_FOR_S within the distance, and the mean
        // velocity over it below the speed.
        let mut oldest = latest;
        let mut near = a.distance <= REACHED_WITHIN_M;
        for s in recent.take_while(|s| s.phase == Phase::Plan(SegmentKind::Hover)) {
            if latest.t - s.t > REACHED_FOR_S {
                break;
            }
            near &= distance(s) <= REACHED_WITHIN_M;
            oldest = s;
        }
        let span = latest.t - oldest.t;
        if near && span >= REACHED_FOR_S - 0.01 {
            let (p, q) = (end_effector(latest), end_effector(oldest));
            let moved = (p[0] - q[0]).hypot(p[1] - q[1]);
            a.reached = moved / span <= REACHED_SLOWER_THAN_M_S;
        }
    }

    /// Starts following a goto flight armed with `plan` on `vehicle`.
    pub fn armed(&mut self, vehicle: &Vehicle, plan: &GotoPlan) {
        self.flying = goto::final_ee_target(vehicle, plan).map(|target| Arrival {
            target,
            distance: f64::NAN,
            truth: false,
            estimate: f64::NAN,
            reached: false,
        });
    }
}

/// Arm 1's end effector in a sample [m]: the ground truth where the link has it (as `goto
/// --fly`'s arrival), else the measured state's through the vehicle file's geometry.
fn end_effector(s: &Sample) -> [f64; 2] {
    if s.true_ee[0].iter().all(|v| v.is_finite()) {
        s.true_ee[0]
    } else {
        s.ee[0]
    }
}

/// World (x, z) [m] ↔ the side view's pixels, to scale.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub rect: Rect,
    /// World x at the view's left edge [m].
    x_left: f64,
    /// Pixels per metre.
    scale: f64,
}

impl View {
    fn new(rect: Rect, centre_x: f64) -> Self {
        let scale = (rect.width() as f64 / VIEW_WIDTH_M).min(rect.height() as f64 / VIEW_HEIGHT_M);
        Self {
            rect,
            x_left: centre_x - rect.width() as f64 / scale / 2.0,
            scale,
        }
    }

    /// The ground (z = 0) is the view's bottom, 10 px up.
    fn ground_y(&self) -> f64 {
        self.rect.bottom() as f64 - 10.0
    }

    pub fn to_screen(self, p: [f64; 2]) -> Pos2 {
        Pos2::new(
            (self.rect.left() as f64 + (p[0] - self.x_left) * self.scale) as f32,
            (self.ground_y() + p[1] * self.scale) as f32,
        )
    }

    pub fn to_world(self, p: Pos2) -> [f64; 2] {
        [
            self.x_left + (p.x - self.rect.left()) as f64 / self.scale,
            (p.y as f64 - self.ground_y()) / self.scale,
        ]
    }
}

/// Half the drawn body's length [m]: the farthest rotor's x, at least 0.1 m.
pub fn half_span(vehicle: &Vehicle) -> f64 {
    vehicle
        .rotors
        .positions
        .iter()
        .map(|r| r.x.abs())
        .fold(0.1, f64::max)
}

/// Draws one pose of `vehicle` (P0, pitch, absolute link angles) into the view.
fn draw_pose(
    painter: &egui::Painter,
    view: &View,
    vehicle: &Vehicle,
    pose: ([f64; 2], f64, &[f64]),
    colours: (Color32, Color32),
) {
    let (p0, theta0, q) = pose;
    let span = half_span(vehicle);
    let end = |x: f64| {
        let r = rotate_xz(theta0, [x, 0.0]);
        [p0[0] + r[0], p0[1] + r[1]]
    };
    painter.line_segment(
        [view.to_screen(end(-span)), view.to_screen(end(span))],
        Stroke::new(4.0, colours.0),
    );
    let mut k = 0;
    let mut joints = [[0.0; 2]; MAX_LINKS + 1];
    for arm in &vehicle.arms {
        let m = arm.links.len();
        let q_arm = q.get(k..(k + m).min(q.len())).unwrap_or(&[]);
        arm.joint_positions(p0, theta0, arm.attachment, q_arm, &mut joints);
        k += m;
        let pts: Vec<Pos2> = joints[..=m.min(MAX_LINKS)]
            .iter()
            .map(|p| view.to_screen(*p))
            .collect();
        painter.add(egui::Shape::line(pts, Stroke::new(3.0, colours.1)));
    }
}

/// The measured pose of a sample: P0, pitch, absolute link angles.
fn measured_pose(vehicle: &Vehicle, s: &Sample, q: &mut [f64]) -> ([f64; 2], f64) {
    let n = vehicle.link_count().min(q.len()).min(MAX_LINKS);
    vehicle.absolute_from_relative(s.theta0, &s.theta[..n], &mut q[..n]);
    ([s.p0[0], s.p0[2]], s.theta0)
}

/// The side view: the live vehicle (from `latest`), its nominal ghost, the queue's targets
/// and planned poses, the flown target's marker. A click places a target. `planning` is the
/// station's model of the vehicle (identified values applied), `site` its geofence.
pub fn side_view_ui(
    ui: &mut Ui,
    gp: &mut GotoPanel,
    latest: Option<&Sample>,
    planning: &Vehicle,
    site: &Site,
) {
    // 2 : 1, at most 480 px wide: the live plots stay on a 720-pixel screen.
    let w = ui.available_width().clamp(240.0, 480.0);
    let (rect, response) = ui.allocate_exact_size(egui::vec2(w, w / 2.0), Sense::click());
    let response = response.on_hover_text(
        "The flight's x–z plane to scale. Click: an end-effector target (arm 1's tip); \
         Shift-click: a base target (P0).",
    );
    let view = View::new(rect, gp.from[0]);
    gp.view = Some(view);
    let painter = ui.painter_at(rect);
    draw_scene(&painter, &view, ui.visuals().extreme_bg_color, site);
    let ghost = Color32::from_gray(110);
    if let Some(plan) = &gp.plan {
        for t in &plan.transfers {
            let pose = ([t.to.x0, t.to.z0], 0.0, t.to.q.as_slice());
            draw_pose(&painter, &view, planning, pose, (ghost, ghost));
        }
    }
    let live = (
        Color32::from_rgb(70, 130, 200),
        Color32::from_rgb(220, 120, 40),
    );
    let mut q = [0.0; MAX_LINKS];
    let n = planning.link_count().min(MAX_LINKS);
    if let Some(s) = latest {
        // The nominal's ghost, then the vehicle as measured.
        let ghost_pose = ([s.p0_d[0], s.p0_d[2]], s.theta0_d, &s.q_d[..n]);
        draw_pose(&painter, &view, planning, ghost_pose, (ghost, ghost));
        let (p0, th) = measured_pose(planning, s, &mut q);
        draw_pose(&painter, &view, planning, (p0, th, &q[..n]), live);
    } else {
        let start = transfer::hover_pose(planning, gp.from);
        let pose = ([start.x0, start.z0], 0.0, start.q.as_slice());
        draw_pose(&painter, &view, planning, pose, live);
    }
    draw_targets(&painter, &view, gp);
    let caption = match response.hover_pos().map(|p| view.to_world(p)) {
        Some([x, z]) => format!("x {x:.2} m  z {z:.2} m (NED: z < 0 above the ground)"),
        None => "Click: an end-effector target; Shift-click: a base target".into(),
    };
    painter.text(
        rect.left_top() + egui::vec2(6.0, 4.0),
        egui::Align2::LEFT_TOP,
        caption,
        egui::FontId::monospace(12.0),
        ui.visuals().text_color(),
    );
    if response.clicked() {
        if let Some(p) = response.interact_pointer_pos() {
            let base = ui.input(|i| i.modifiers.shift);
            gp.click(view.to_world(p), base, planning, site);
        }
    }
}

/// The view's background, the ground (z = 0) and the site's geofence, where it falls.
fn draw_scene(painter: &egui::Painter, view: &View, background: Color32, site: &Site) {
    let rect = view.rect;
    painter.rect_filled(rect, 4.0, background);
    let ground = view.ground_y() as f32;
    painter.line_segment(
        [
            Pos2::new(rect.left(), ground),
            Pos2::new(rect.right(), ground),
        ],
        Stroke::new(2.0, Color32::from_rgb(120, 100, 80)),
    );
    // The geofence's x edges and its top.
    let fence = Stroke::new(1.0, Color32::from_rgb(200, 60, 60));
    let (lo, hi) = (site.geofence_min, site.geofence_max);
    let corners = [[lo[0], lo[2]], [hi[0], lo[2]], [hi[0], 0.0], [lo[0], 0.0]];
    let pts: Vec<Pos2> = corners.iter().map(|p| view.to_screen(*p)).collect();
    painter.add(egui::Shape::closed_line(pts, fence));
}

/// The queue's numbered targets, and the flown target's marker with its distance to go.
fn draw_targets(painter: &egui::Painter, view: &View, gp: &GotoPanel) {
    for (i, w) in gp.queue.iter().enumerate() {
        let c = view.to_screen(w.target.point());
        let colour = match w.target {
            Target::EndEffector(_) => Color32::from_rgb(60, 200, 90),
            Target::Base(_) => Color32::from_rgb(90, 160, 255),
        };
        painter.circle_stroke(c, 6.0, Stroke::new(2.0, colour));
        painter.text(
            c + egui::vec2(8.0, -8.0),
            egui::Align2::LEFT_BOTTOM,
            format!("{}", i + 1),
            egui::FontId::proportional(13.0),
            colour,
        );
    }
    let Some(a) = &gp.flying else {
        return;
    };
    let c = view.to_screen(a.target);
    let colour = if a.reached {
        Color32::from_rgb(60, 200, 90)
    } else {
        Color32::YELLOW
    };
    painter.circle_stroke(c, 10.0, Stroke::new(2.5, colour));
    let text = if a.reached {
        "reached".to_string()
    } else if a.distance.is_finite() {
        format!("{:.1} cm to go", a.distance * 100.0)
    } else {
        "armed".to_string()
    };
    painter.text(
        c + egui::vec2(12.0, 8.0),
        egui::Align2::LEFT_TOP,
        text,
        egui::FontId::proportional(13.0),
        colour,
    );
}

/// The flown target's arrival in words, under the side view.
fn arrival_text(a: &Arrival) -> String {
    let at = format!("({:.3}, {:.3}) m", a.target[0], a.target[1]);
    let from = if a.truth {
        "the true end effector"
    } else {
        "the estimated end effector"
    };
    if a.reached {
        format!(
            "Target {at} reached by {from}: within {:.0} cm, slower than {:.0} cm/s, for {} s",
            REACHED_WITHIN_M * 100.0,
            REACHED_SLOWER_THAN_M_S * 100.0,
            REACHED_FOR_S
        )
    } else if a.distance.is_finite() {
        let mut text = format!("Target {at}: {:.1} cm to go ({from})", a.distance * 100.0);
        if a.truth && a.estimate <= REACHED_WITHIN_M && a.distance > REACHED_WITHIN_M {
            text += &format!(
                ". The station's estimate is {:.1} cm from it: the vehicle is not the station's \
                 model of it (an arm offset, the mass). Identify it (Before the first flight, \
                 Mass properties) and fly again.",
                a.estimate * 100.0
            );
        }
        text
    } else {
        format!("Target {at}: armed")
    }
}

/// The queue under the side view: the split, each target's plan (duration, binding limit)
/// with its remove button, the refusal, and whether Arm flies the queue. `locked` while a
/// flight runs: the queue it flies is not edited under it.
pub fn queue_ui(ui: &mut Ui, gp: &mut GotoPanel, planning: &Vehicle, site: &Site, locked: bool) {
    ui.add_enabled_ui(!locked, |ui| {
        ui.horizontal(|ui| {
            ui.label("End-effector targets move:");
            for (s, label, hint) in [
                (
                    Split::Both,
                    "both",
                    "least effort: the arm first, the base for the rest",
                ),
                (
                    Split::Arm,
                    "the arm",
                    "the base holds; the arm's inverse kinematics",
                ),
                (Split::Base, "the base", "the arm holds its angles"),
            ] {
                ui.radio_value(&mut gp.split, s, label).on_hover_text(hint);
            }
        });
        let mut remove = None;
        let plan = gp.plan.as_ref();
        for (i, w) in gp.queue.iter().enumerate() {
            ui.horizontal_wrapped(|ui| {
                if ui
                    .small_button("remove")
                    .on_hover_text("Remove this target")
                    .clicked()
                {
                    remove = Some(i);
                }
                let t = plan.and_then(|p| p.transfers.get(i));
                ui.label(match t {
                    Some(t) => format!("{}. {}", i + 1, goto::describe(t)),
                    None => format!("{}. {} (not planned)", i + 1, w.target),
                });
            });
        }
        if let Some(p) = plan {
            let n = p.transfers.len();
            let total: f64 = p.transfers.iter().map(|t| t.duration).sum();
            ui.label(format!(
                "Go flies {n} transfer{} ({total:.2} s), rest to rest, then holds the last pose \
                 until Land",
                if n == 1 { "" } else { "s" }
            ));
        }
        if let Some(a) = &gp.flying {
            ui.label(arrival_text(a));
        }
        if let Some(i) = remove {
            gp.remove(i, planning, site);
        }
        if let Some(r) = &gp.refusal {
            ui.colored_label(Color32::from_rgb(220, 80, 60), r);
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!gp.queue.is_empty(), egui::Button::new("Clear targets"))
                .clicked()
            {
                gp.queue.clear();
                gp.plan = None;
                gp.refusal = None;
            }
            ui.checkbox(
                &mut gp.fly_queue,
                RichText::new("Arm flies the targets (Take off, then Go)"),
            )
            .on_hover_text(
                "On: Arm arms a flight to the targets, planned again on the station's model of \
                 the vehicle; Take off climbs to the hover, Go flies the transfers, and the \
                 last pose is held until Land. Off: Arm flies the designed trajectory.",
            );
        });
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hold of `seconds` at 100 Hz after a transfer, the estimated end effector at `ee` and
    /// the true one at `truth` [m].
    fn hold(seconds: f64, ee: [f64; 2], truth: [f64; 2]) -> Vec<Sample> {
        let mut v = Vec::new();
        let mut s = Sample::empty();
        s.phase = Phase::Plan(SegmentKind::Transfer);
        v.push(s);
        for k in 0..=(seconds * 100.0) as usize {
            let mut s = Sample::empty();
            s.t = 1.0 + k as f64 / 100.0;
            s.phase = Phase::Plan(SegmentKind::Hover);
            s.ee[0] = ee;
            s.true_ee[0] = truth;
            v.push(s);
        }
        v
    }

    fn following(target: [f64; 2]) -> GotoPanel {
        GotoPanel {
            flying: Some(Arrival {
                target,
                distance: f64::NAN,
                truth: false,
                estimate: f64::NAN,
                reached: false,
            }),
            ..Default::default()
        }
    }

    /// Reached takes the full 0.5 s within 2 cm, judged on the truth where there is one; an
    /// estimate within 2 cm of a target the truth misses says the model is wrong.
    #[test]
    fn the_marker_is_reached_on_the_truth_after_half_a_second() {
        let target = [0.3, -0.7];
        let near = [0.31, -0.7];
        let mut gp = following(target);
        gp.follow(hold(0.4, near, near).iter());
        let a = gp.flying.expect("followed");
        assert!(!a.reached && a.truth && (a.distance - 0.01).abs() < 1e-9);
        gp.follow(hold(0.6, near, near).iter());
        assert!(gp.flying.is_some_and(|a| a.reached));

        // The estimate is there, the truth 6 cm off: not reached, and the text says why.
        let mut gp = following(target);
        gp.follow(hold(2.0, near, [0.36, -0.7]).iter());
        let a = gp.flying.expect("followed");
        assert!(!a.reached && (a.distance - 0.06).abs() < 1e-9);
        let text = arrival_text(&a);
        assert!(
            text.contains("6.0 cm to go (the true end effector)"),
            "{text}"
        );
        assert!(text.contains("not the station's model"), "{text}");

        // No truth (hardware): the estimate decides.
        let mut gp = following(target);
        gp.follow(hold(0.6, near, [f64::NAN; 2]).iter());
        let a = gp.flying.expect("followed");
        assert!(a.reached && !a.truth);
        assert!(arrival_text(&a).contains("by the estimated end effector"));
    }
}
