//! Dumps the face-region vertices and their evaluation regions (x y z region per line).
use facerig_core::{LoadOptions, Silent, Template};
fn main() {
    let t = Template::load(&LoadOptions::default(), &Silent).unwrap();
    let s = facerig_fit::EvalSetup::from_template(&t);
    for (i, &r) in s.regions.of_vertex.iter().enumerate() {
        let p = t.neutral.positions[i];
        println!("{} {} {} {}", p.x, p.y, p.z, r);
    }
}
