//! Prints the hemisphere solver's separation for a few sizes.
fn main() {
    for n in [144usize, 100, 60, 200] {
        let t = std::time::Instant::now();
        let d = planner_server::view_space::hemisphere_directions(n).expect("ok");
        println!(
            "n={n} sep={:.3} deg in {:?}",
            planner_server::view_space::min_separation(&d).to_degrees(),
            t.elapsed()
        );
    }
}
