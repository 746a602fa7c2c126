//! Measures the assembly checks (docs/assembly.md): the template on its generic
//! neutral (reference), and for sampled subjects the assembled rig against the
//! unassembled one (secondary parts left at the template's positions).
//!
//! cargo run --release --ignore-rust-version -p facerig-assembly --example measure -- [SEEDS] [--synth]
//!
//! SEEDS: comma-separated identity seeds (default 1,2,3,4,5). Shapes: the template's
//! deltas on the subject (method `template`); with --synth, the synthetic population's
//! personalized shapes of the subject (facerig_synth), which the lids' own motion varies.

use facerig_assembly::{unassembled, Assembler, Checker};
use facerig_core::identity::sample_identity;
use facerig_core::{LoadOptions, Silent, Template};
use std::time::Instant;

fn line(label: &str, r: &facerig_assembly::CheckReport) {
    println!(
        "{label:<28} teeth {:6.2} mm {:5} pts | eyes {:6.2} mm {:5} pts | gap {:5.2} mm | lash {:5.2} mm | contact {:6.2} mm | pass {} {:?}",
        r.teeth_through_lips.value_mm,
        r.teeth_through_lips.points.unwrap_or(0),
        r.eyeballs_through_lids.value_mm,
        r.eyeballs_through_lids.points.unwrap_or(0),
        r.lid_gap_at_blink.value_mm,
        r.lash_to_lid.value_mm,
        r.lid_eyeball_contact.value_mm,
        r.pass,
        r.failed
    );
}

/// Largest excess over the reference across poses: teeth depth, teeth points, eye
/// depth, eye points, lash distance; and the contact deviation.
fn excess(m: &facerig_assembly::Measures, r: &facerig_assembly::Measures) -> String {
    let mut e = [f32::NEG_INFINITY; 5];
    for (a, b) in m.poses.iter().zip(&r.poses) {
        e[0] = e[0].max(a.teeth_lips_max_mm - b.teeth_lips_max_mm);
        e[1] = e[1].max(a.teeth_lips_points as f32 - b.teeth_lips_points as f32);
        e[2] = e[2].max(a.eyeballs_lids_max_mm - b.eyeballs_lids_max_mm);
        e[3] = e[3].max(a.eyeballs_lids_points as f32 - b.eyeballs_lids_points as f32);
        e[4] = e[4].max(a.lash_lid_max_mm - b.lash_lid_max_mm);
    }
    let c = (0..2).map(|k| (m.lid_eyeball_mm[k] - r.lid_eyeball_mm[k]).abs()).fold(0.0, f32::max);
    format!("excess: teeth {:5.2} mm {:4} pts | eyes {:5.2} mm {:4} pts | lash {:5.2} mm | contact {:5.2} mm | gap {:4.2} {:4.2}", e[0], e[1], e[2], e[3], e[4], c, m.lid_gap_mm[0], m.lid_gap_mm[1])
}

const CHECKS: [&str; 5] = ["teeth_through_lips", "eyeballs_through_lids", "lid_gap_at_blink", "lash_to_lid", "lid_eyeball_contact"];

fn summary(r: &facerig_assembly::CheckReport, k: usize) -> &facerig_assembly::checks::CheckSummary {
    match k {
        0 => &r.teeth_through_lips,
        1 => &r.eyeballs_through_lids,
        2 => &r.lid_gap_at_blink,
        3 => &r.lash_to_lid,
        _ => &r.lid_eyeball_contact,
    }
}

/// One markdown row over subjects: per check the largest excess over the reference at
/// any pose (penetration depth / points, lash distance), the largest lid gap, the largest
/// contact deviation, each with the subjects passing; then the subjects passing all
/// assembly checks.
fn row(label: &str, rows: &[(facerig_assembly::Measures, facerig_assembly::CheckReport)], reference: &facerig_assembly::Measures) {
    let mut cells = vec![label.to_string()];
    let n = rows.len();
    let pass = |k: usize| rows.iter().filter(|(_, r)| summary(r, k).pass).count();
    let mut e = [f32::NEG_INFINITY; 7];
    for (m, _) in rows {
        for (a, b) in m.poses.iter().zip(&reference.poses) {
            e[0] = e[0].max(a.teeth_lips_max_mm - b.teeth_lips_max_mm);
            e[1] = e[1].max(a.teeth_lips_points as f32 - b.teeth_lips_points as f32);
            e[2] = e[2].max(a.eyeballs_lids_max_mm - b.eyeballs_lids_max_mm);
            e[3] = e[3].max(a.eyeballs_lids_points as f32 - b.eyeballs_lids_points as f32);
            e[4] = e[4].max(a.lash_lid_max_mm - b.lash_lid_max_mm);
        }
        e[5] = e[5].max(m.lid_gap_mm[0].max(m.lid_gap_mm[1]));
        e[6] = e[6].max((0..2).map(|k| (m.lid_eyeball_mm[k] - reference.lid_eyeball_mm[k]).abs()).fold(0.0, f32::max));
    }
    cells.push(format!("{:+.2} mm / {:+.0} pts ({}/{n})", e[0], e[1], pass(0)));
    cells.push(format!("{:+.2} mm / {:+.0} pts ({}/{n})", e[2], e[3], pass(1)));
    cells.push(format!("{:.2} mm ({}/{n})", e[5], pass(2)));
    cells.push(format!("{:+.2} mm ({}/{n})", e[4], pass(3)));
    cells.push(format!("{:.2} mm ({}/{n})", e[6], pass(4)));
    cells.push(format!("{}/{n}", rows.iter().filter(|(_, r)| r.assembly_pass).count()));
    println!("| {} |", cells.join(" | "));
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let synth = args.iter().any(|a| a == "--synth");
    let seeds: Vec<u64> = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .map(|s| s.split(',').map(|x| x.parse().expect("seed")).collect())
        .unwrap_or(vec![1, 2, 3, 4, 5]);
    let template = Template::load(&LoadOptions::default(), &Silent).expect("template");
    let t0 = Instant::now();
    let assembler = Assembler::new(&template).expect("assembler");
    println!("Assembler::new {:.3} s", t0.elapsed().as_secs_f64());
    let t0 = Instant::now();
    let checker = Checker::new(&template).expect("checker");
    println!("Checker::new {:.3} s", t0.elapsed().as_secs_f64());
    let t0 = Instant::now();
    let reference = checker.measure(&template.neutral.positions, &template.blendshapes);
    println!("reference measure {:.3} s", t0.elapsed().as_secs_f64());
    let self_report = reference.compare(&reference);
    line("template (reference)", &self_report);
    println!("reference lid gap {:?} contact {:?}", reference.lid_gap_mm, reference.lid_eyeball_mm);
    let mut tables: [Vec<(facerig_assembly::Measures, facerig_assembly::CheckReport)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let pop = synth.then(|| facerig_synth::Population::new(&template));
    for seed in seeds {
        let (neutral, shapes) = if let Some(pop) = &pop {
            use rand::SeedableRng;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let s = facerig_synth::subject::make_subject(pop, &template, format!("S{seed}"), &mut rng);
            (s.neutral, s.blendshapes)
        } else {
            let (_, mesh) = sample_identity(&template, seed, 1.0);
            (mesh.positions, template.blendshapes.clone())
        };
        // The subject as a scan whose secondary parts are wrong: the template's.
        let (un_neutral, un_shapes) = unassembled(&template, &neutral, &shapes).expect("unassembled");
        let t0 = Instant::now();
        let a = assembler.assemble(&template, &un_neutral, &shapes).expect("assemble");
        let assemble_s = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let m = checker.measure(&a.neutral.positions, &a.shapes);
        let measure_s = t0.elapsed().as_secs_f64();
        // Against the identity's own (consistently sampled) secondary parts.
        let skin = assembler.skin().end as usize;
        let err: Vec<f32> = (skin..neutral.len()).map(|i| 10.0 * a.neutral.positions[i].distance(neutral[i])).collect();
        println!(
            "seed {seed}: assemble {assemble_s:.3} s, measure {measure_s:.3} s; secondary vs identity's own: mean {:.3} max {:.3} mm; skin residual rms {:.3} mm; moved mean {:.2} max {:.2} mm",
            err.iter().sum::<f32>() / err.len() as f32,
            err.iter().copied().fold(0.0, f32::max),
            a.neutral.report.skin_residual_rms_mm,
            a.neutral.report.secondary_moved_mean_mm,
            a.neutral.report.secondary_moved_max_mm
        );
        let rep = m.compare(&reference);
        line(&format!("  seed {seed} assembled"), &rep);
        if std::env::var("VERBOSE").is_ok() {
            for (a, r) in m.poses.iter().zip(&reference.poses) {
                if rep.teeth_through_lips.failing_poses.contains(&a.name) || rep.eyeballs_through_lids.failing_poses.contains(&a.name) || rep.lash_to_lid.failing_poses.contains(&a.name) {
                    println!("    {:<22} teeth {:5.2}/{:5.2} mm {:4}/{:4} | eyes {:5.2}/{:5.2} mm {:4}/{:4} | lash {:5.2}/{:5.2}", a.name, a.teeth_lips_max_mm, r.teeth_lips_max_mm, a.teeth_lips_points, r.teeth_lips_points, a.eyeballs_lids_max_mm, r.eyeballs_lids_max_mm, a.eyeballs_lids_points, r.eyeballs_lids_points, a.lash_lid_max_mm, r.lash_lid_max_mm);
                }
            }
        }
        {
            let u = checker.measure(&un_neutral, &un_shapes);
            let (_, own_shapes) = unassembled(&template, &neutral, &shapes).unwrap();
            let o = checker.measure(&neutral, &own_shapes);
            let (uc, oc) = (u.compare(&reference), o.compare(&reference));
            tables[0].push((m.clone(), m.compare(&reference)));
            tables[1].push((o, oc));
            tables[2].push((u, uc));
        }
        if std::env::var("EXCESS").is_ok() {
            let u = checker.measure(&un_neutral, &un_shapes);
            let (_, own_shapes) = unassembled(&template, &neutral, &shapes).unwrap();
            let o = checker.measure(&neutral, &own_shapes);
            println!("  assembled   {}", excess(&m, &reference));
            println!("  own parts   {}", excess(&o, &reference));
            println!("  unassembled {}", excess(&u, &reference));
            continue;
        }
        let u = checker.measure(&un_neutral, &un_shapes);
        line(&format!("  seed {seed} unassembled"), &u.compare(&reference));
        // The identity's own parts with template deltas (what generate did before).
        let (_, own_shapes) = unassembled(&template, &neutral, &shapes).unwrap();
        let o = checker.measure(&neutral, &own_shapes);
        line(&format!("  seed {seed} own parts"), &o.compare(&reference));
    }
    println!("\n| rig | {} | assembly checks pass |", CHECKS.join(" | "));
    println!("|---|{}---|", "---|".repeat(CHECKS.len()));
    row("template on its neutral (reference)", &[(reference.clone(), self_report)], &reference);
    row("assembled", &tables[0], &reference);
    row("identity's own parts, template secondary deltas", &tables[1], &reference);
    row("unassembled (template's parts and deltas)", &tables[2], &reference);
}
