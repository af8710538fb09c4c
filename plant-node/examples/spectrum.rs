//! Prints the open-loop growth rate of each preset, and of `ieee39-4area` over a sweep of K_E:
//! the numbers behind the K_E choice in docs/paper-fidelity.md.
use plant_node::analysis::open_loop_growth_rate;
use plant_node::{PlantSystem, Preset, SystemModel};

fn main() {
    for p in [
        Preset::Ieee39FourArea,
        Preset::PaperAppendixB,
        Preset::TwoAreaTextbook,
    ] {
        println!(
            "{:20} growth rate {:+.4} /s",
            p.name(),
            open_loop_growth_rate(&p.system().model)
        );
    }
    let base = Preset::Ieee39FourArea;
    let table_h = [10.0, 6.6706, 6.6706, 6.4515];
    for ke in [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0] {
        let mut params = base.params().unwrap();
        for p in params.iter_mut() {
            p.ace_integral_gain = ke;
        }
        let sys = PlantSystem::from_params("sweep", params.clone(), base.tie_lines());
        let mut printed_h = params.clone();
        for (p, h) in printed_h.iter_mut().zip(table_h) {
            p.inertia_h_s = h;
        }
        let printed = SystemModel::from_params(&printed_h, &base.tie_lines());
        println!(
            "K_E = {ke:4}: growth rate {:+.4} /s (Table 2's H as printed: {:+.4} /s)",
            open_loop_growth_rate(&sys.model),
            open_loop_growth_rate(&printed)
        );
    }
}
