use host_trainer::scenario::Scenario;
use host_trainer::sim::{SimWorld, SpherePlacement};
#[test]
fn probe() {
    let s = Scenario::default();
    for i in 0..=15 { let p = i as f32 * 0.004; let _ = SimWorld::new(&s, SpherePlacement::Resting { entry_p_m: p }).unwrap(); }
}
