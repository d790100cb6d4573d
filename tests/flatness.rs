//! Sec. IV: golden values, hover, symmetry, exact derivatives, envelope continuity, modes.

mod common;
use common::*;
use pam_station::flatness::*;
use pam_station::vehicle::GRAVITY;

/// CONVENTIONS §3: preset (c), ramp = 0, dynamic mode, paper vehicle, from an independent
/// symbolic Lagrangian derivation.
#[test]
fn golden_values_preset_c() {
    let v = paper();
    let plan = task(&v, "c", Some(0.0));
    let mut ws = Workspace::new(&v);
    let golden = [
        (
            0.5,
            [
                0.205052041,
                0.221631825,
                -0.891618948,
                15.598489067,
                0.234726352,
                0.261474921,
                0.094423236,
                0.399547747,
                0.453449841,
            ],
        ),
        (
            1.25,
            [
                0.122746295,
                -0.428844462,
                -0.692935919,
                15.593351746,
                0.131855935,
                0.152644012,
                0.060394967,
                0.226319555,
                0.261799388,
            ],
        ),
    ];
    for (t, g) in golden {
        let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
        let l = &ws.links;
        let got = [
            n.theta0, n.dtheta0, n.ddtheta0, n.u_t, n.u_r, l[0].tau, l[1].tau, l[0].theta,
            l[1].theta,
        ];
        let names = [
            "theta0",
            "dtheta0",
            "ddtheta0",
            "u_t",
            "u_r",
            "tau_1_1",
            "tau_1_2",
            "theta_1_1",
            "theta_1_2",
        ];
        for ((name, want), have) in names.iter().zip(g).zip(got) {
            assert!(
                (want - have).abs() < 1e-6,
                "t = {t}: {name} = {have}, golden {want}"
            );
        }
    }
}
