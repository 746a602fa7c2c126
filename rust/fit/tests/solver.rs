//! The bounded least-squares solver against brute force (every active set enumerated)
//! on small problems, and against SciPy's `lsq_linear` on stored fixtures.

use facerig_fit::solver::{bounded_least_squares, normal_equations, solve_box_qp, BoxOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Objective ½xᵀHx − gᵀx.
fn objective(h: &[f64], g: &[f64], x: &[f64]) -> f64 {
    let n = x.len();
    let mut f = 0.0;
    for i in 0..n {
        for j in 0..n {
            f += 0.5 * x[i] * h[j * n + i] * x[j];
        }
        f -= g[i] * x[i];
    }
    f
}

/// Gaussian elimination with partial pivoting; None when singular.
fn solve_dense(mut m: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[p][c].abs() < 1e-14 {
            return None;
        }
        m.swap(c, p);
        b.swap(c, p);
        let pivot = m[c].clone();
        for r in c + 1..n {
            let f = m[r][c] / pivot[c];
            m[r].iter_mut().zip(&pivot).skip(c).for_each(|(x, p)| *x -= f * p);
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        x[r] = (b[r] - (r + 1..n).map(|k| m[r][k] * x[k]).sum::<f64>()) / m[r][r];
    }
    Some(x)
}

/// The minimiser found by trying every assignment of each variable to lower bound,
/// upper bound or free (3ⁿ active sets), keeping the best feasible stationary point.
fn brute_force(h: &[f64], g: &[f64], lo: f64, hi: f64) -> Vec<f64> {
    let n = g.len();
    let mut best = (f64::INFINITY, vec![0.0; n]);
    for code in 0..3usize.pow(n as u32) {
        let mut state = vec![0u8; n];
        let mut c = code;
        for s in state.iter_mut() {
            *s = (c % 3) as u8;
            c /= 3;
        }
        let mut x: Vec<f64> = state.iter().map(|&s| if s == 1 { hi } else { lo }).collect();
        let free: Vec<usize> = (0..n).filter(|&i| state[i] == 2).collect();
        if !free.is_empty() {
            let m = free.iter().map(|&i| free.iter().map(|&j| h[j * n + i]).collect()).collect();
            let rhs = free
                .iter()
                .map(|&i| g[i] - (0..n).filter(|j| state[*j] != 2).map(|j| h[j * n + i] * x[j]).sum::<f64>())
                .collect();
            let Some(z) = solve_dense(m, rhs) else { continue };
            if z.iter().any(|&v| v < lo - 1e-12 || v > hi + 1e-12) {
                continue;
            }
            free.iter().zip(&z).for_each(|(&i, &v)| x[i] = v);
        }
        let f = objective(h, g, &x);
        if f < best.0 {
            best = (f, x);
        }
    }
    best.1
}

fn random_problem(rng: &mut ChaCha8Rng, n: usize) -> (Vec<f64>, usize, Vec<f64>) {
    let m = n + rng.random_range(1..12);
    let a: Vec<f64> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    // Truth partly outside [0, 1], so solutions hit both bounds.
    let x: Vec<f64> = (0..n).map(|_| rng.random_range(-0.7..1.7)).collect();
    let b = (0..m).map(|r| (0..n).map(|j| a[j * m + r] * x[j]).sum::<f64>() + 0.1 * rng.random_range(-1.0..1.0)).collect();
    (a, m, b)
}

#[test]
fn matches_brute_force_on_small_problems() {
    let mut at_bounds = [0usize; 2];
    for seed in 0..600u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 1 + (seed as usize % 6);
        let (a, m, b) = random_problem(&mut rng, n);
        let w = bounded_least_squares(&a, m, n, &b, 0.0, 1.0).unwrap();
        let (h, g) = normal_equations(&a, m, n, &b);
        let want = brute_force(&h, &g, 0.0, 1.0);
        for (j, (x, y)) in w.iter().zip(&want).enumerate() {
            assert!((x - y).abs() < 1e-6, "seed {seed}, n {n}, weight {j}: {x} vs brute force {y}");
            assert!((0.0..=1.0).contains(x), "seed {seed}: weight {x} outside [0, 1]");
        }
        at_bounds[0] += w.iter().filter(|&&x| x == 0.0).count();
        at_bounds[1] += w.iter().filter(|&&x| x == 1.0).count();
    }
    // The problems exercise both bounds.
    assert!(at_bounds[0] > 100 && at_bounds[1] > 100, "{at_bounds:?}");
}

#[test]
fn warm_start_and_general_bounds_reach_the_same_optimum() {
    for seed in 0..200u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let n = 1 + (seed as usize % 6);
        let (a, m, b) = random_problem(&mut rng, n);
        let (h, g) = normal_equations(&a, m, n, &b);
        let want = brute_force(&h, &g, -0.25, 0.75);
        let start: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..2.0)).collect();
        let got = solve_box_qp(&h, &g, &vec![-0.25; n], &vec![0.75; n], Some(&start), &BoxOptions::default()).unwrap();
        for (x, y) in got.x.iter().zip(&want) {
            assert!((x - y).abs() < 1e-6, "seed {seed}: {x} vs {y}");
        }
        assert!(got.kkt_violation <= 1e-12);
    }
}

#[test]
fn rank_deficient_problems_stay_in_the_box() {
    // Zero columns (the pupil dilations on the face region) and duplicated columns.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (m, n) = (40, 8);
    let mut a: Vec<f64> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    a[2 * m..3 * m].iter_mut().for_each(|v| *v = 0.0);
    let col5: Vec<f64> = a[5 * m..6 * m].to_vec();
    a[6 * m..7 * m].copy_from_slice(&col5);
    let b: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w = bounded_least_squares(&a, m, n, &b, 0.0, 1.0).unwrap();
    assert!(w.iter().all(|x| (0.0..=1.0).contains(x)));
    assert_eq!(w[2], 0.0, "a zero column keeps its lower bound");
    // The objective is that of the reduced problem (columns 2 and 6 removed).
    let keep: Vec<usize> = (0..n).filter(|&j| j != 2 && j != 6).collect();
    let ar: Vec<f64> = keep.iter().flat_map(|&j| a[j * m..(j + 1) * m].to_vec()).collect();
    let (hr, gr) = normal_equations(&ar, m, keep.len(), &b);
    let reduced = brute_force(&hr, &gr, 0.0, 1.0);
    let (h, g) = normal_equations(&a, m, n, &b);
    let fr = objective(&hr, &gr, &reduced);
    let f = objective(&h, &g, &w);
    // Duplicated columns: only the sum w5 + w6 is determined (≤ 2 in the box, so the
    // full problem can do at least as well as the reduced one).
    assert!(f <= fr + 1e-9, "{f} vs reduced {fr}");
}

#[test]
fn bad_input_is_an_error() {
    assert!(solve_box_qp(&[1.0], &[1.0, 2.0], &[0.0], &[1.0], None, &BoxOptions::default()).is_err());
    assert!(solve_box_qp(&[1.0], &[1.0], &[1.0], &[0.0], None, &BoxOptions::default()).is_err());
    assert!(solve_box_qp(&[f64::NAN], &[1.0], &[0.0], &[1.0], None, &BoxOptions::default()).is_err());
}

/// The xorshift64 stream of tests/fixtures/make_lsq_reference.py.
struct Stream(u64);

impl Stream {
    fn new(seed: u64) -> Stream {
        Stream(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1))
    }
    fn uniform(&mut self) -> f64 {
        let mut s = self.0;
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        self.0 = s;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

#[test]
fn matches_scipy_lsq_linear() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/lsq_linear.json")).unwrap();
    let fixture: serde_json::Value = serde_json::from_str(&text).unwrap();
    let problems = fixture["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 26);
    for p in problems {
        let (m, n, seed) = (p["m"].as_u64().unwrap() as usize, p["n"].as_u64().unwrap() as usize, p["seed"].as_u64().unwrap());
        let correlated = p["correlated"].as_bool().unwrap();
        let mut r = Stream::new(seed);
        let common: Vec<f64> = if correlated { (0..m).map(|_| r.uniform()).collect() } else { vec![0.0; m] };
        let scale = if correlated { 0.3 } else { 1.0 };
        let mut a = vec![0.0; m * n];
        for j in 0..n {
            for i in 0..m {
                a[j * m + i] = common[i] + scale * r.uniform();
            }
        }
        let x: Vec<f64> = (0..n).map(|_| 0.5 + 1.2 * r.uniform()).collect();
        let b: Vec<f64> = (0..m).map(|i| (0..n).map(|j| a[j * m + i] * x[j]).sum::<f64>() + 0.1 * r.uniform()).collect();
        let w = bounded_least_squares(&a, m, n, &b, 0.0, 1.0).unwrap();
        let want: Vec<f64> = p["x"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let cost = |w: &[f64]| 0.5 * (0..m).map(|i| ((0..n).map(|j| a[j * m + i] * w[j]).sum::<f64>() - b[i]).powi(2)).sum::<f64>();
        let (ours, theirs) = (cost(&w), p["cost"].as_f64().unwrap());
        assert!((cost(&want) - theirs).abs() < 1e-9 * theirs.max(1.0), "seed {seed}: fixture regenerated differently");
        assert!(ours <= theirs * (1.0 + 1e-12) + 1e-12, "seed {seed}: cost {ours} vs SciPy {theirs}");
        for (j, (x, y)) in w.iter().zip(&want).enumerate() {
            assert!((x - y).abs() < 1e-6, "seed {seed} (m {m}, n {n}), weight {j}: {x} vs SciPy {y}");
        }
    }
}
