//! Blendshape weight vectors as users give them (`rig evaluate --weights`, `textures
//! blend --weights`), checked at the edge before any work: every weight a finite number
//! within [`WEIGHT_LIMIT`] of zero (FACS weights live in [0, 1]; negative and over-driven
//! weights up to ±2 are legitimate art-direction; beyond that a rig is extrapolated into
//! garbage — 1e30 gives points at 3.5e30), or else refused with its place, unless the
//! caller asked to clamp.

use std::path::Path;

/// The largest |weight| accepted.
pub const WEIGHT_LIMIT: f32 = 2.0;

/// What to do with a finite weight outside ±[`WEIGHT_LIMIT`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum OutOfRange {
    /// Refuse it (the default).
    #[default]
    Refuse,
    /// Clamp it to ±[`WEIGHT_LIMIT`] (`--clamp-weights`).
    Clamp,
}

fn shown(w: f64) -> String {
    if w != 0.0 && (w.abs() >= 1e6 || w.abs() < 1e-4) {
        format!("{w:e}")
    } else {
        format!("{w}")
    }
}

/// Checks one weight (`place` names it in the message): finite, within the limit or
/// clamped. Returns the weight to use.
pub fn check_weight(w: f64, policy: OutOfRange, place: &dyn Fn() -> String) -> Result<f32, String> {
    if !w.is_finite() || !(w as f32).is_finite() {
        return Err(format!("{}: weight {w:e} is not a finite number (weights are within ±{WEIGHT_LIMIT})", place()));
    }
    let limit = f64::from(WEIGHT_LIMIT);
    if w.abs() > limit {
        return match policy {
            OutOfRange::Refuse => Err(format!(
                "{}: weight {} is outside [-{WEIGHT_LIMIT}, {WEIGHT_LIMIT}] (pass --clamp-weights to clamp it)",
                place(),
                shown(w)
            )),
            OutOfRange::Clamp => Ok(w.clamp(-limit, limit) as f32),
        };
    }
    Ok(w as f32)
}

/// Checks a whole vector in place (`names[i]` names weight `i`); returns how many were
/// clamped.
pub fn check_weights(weights: &mut [f32], names: &[String], policy: OutOfRange, what: &str) -> Result<usize, String> {
    let mut clamped = 0;
    for (i, w) in weights.iter_mut().enumerate() {
        let name = names.get(i).map_or("?", String::as_str);
        let checked = check_weight(f64::from(*w), policy, &|| format!("{what}: {name}"))?;
        if checked != *w {
            clamped += 1;
        }
        *w = checked;
    }
    Ok(clamped)
}

/// Parses a weights document (`path` names it in errors): a list of weight vectors, each
/// a list of one weight per shape of `names` or an object `{name: weight}` whose names
/// `by_name` resolves (to a dense vector; e.g. `arkit::weights_by_name`). Every weight is
/// checked by [`check_weight`]. Runs before any rig is built, so a bad name or value is
/// reported at once.
pub fn parse_vectors(
    bytes: &[u8],
    path: &Path,
    names: &[String],
    policy: OutOfRange,
    by_name: &dyn Fn(&[String], Vec<(&str, f32)>) -> Result<Vec<f32>, String>,
) -> Result<Vec<Vec<f32>>, String> {
    let p = path.display();
    let doc: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| format!("{p}: not valid JSON: {e}"))?;
    let Some(list) = doc.as_array() else { return Err(format!("{p}: expected a list of weight vectors")) };
    let mut vectors = Vec::with_capacity(list.len());
    for (k, item) in list.iter().enumerate() {
        let place = |what: &str| format!("{p}: weight vector {k}{what}");
        let w: Vec<f32> = match item {
            serde_json::Value::Array(a) => {
                if a.len() != names.len() {
                    return Err(format!("{}: {} weights, the rig has {} blendshapes", place(""), a.len(), names.len()));
                }
                a.iter()
                    .enumerate()
                    .map(|(i, v)| {
                        let x = v.as_f64().ok_or_else(|| format!("{}: {v} is not a number", place(&format!(", weight {i} ({})", names[i]))))?;
                        check_weight(x, policy, &|| place(&format!(", weight {i} ({})", names[i])))
                    })
                    .collect::<Result<_, _>>()?
            }
            serde_json::Value::Object(o) => {
                let mut pairs = Vec::with_capacity(o.len());
                for (name, v) in o {
                    let x = v.as_f64().ok_or_else(|| format!("{}: {v} is not a number", place(&format!(", {name}"))))?;
                    pairs.push((name.as_str(), check_weight(x, policy, &|| place(&format!(", {name}")))?));
                }
                by_name(names, pairs).map_err(|e| format!("{}: {e}", place("")))?
            }
            _ => return Err(format!("{}: expected a list or an object", place(""))),
        };
        vectors.push(w);
    }
    Ok(vectors)
}

/// The exact-name resolver: every name one of `names`, each at most once.
pub fn by_exact_name(names: &[String], pairs: Vec<(&str, f32)>) -> Result<Vec<f32>, String> {
    let mut out = vec![0.0; names.len()];
    let mut seen = vec![false; names.len()];
    for (name, w) in pairs {
        let i = names.iter().position(|n| n == name).ok_or_else(|| format!("no blendshape {name}"))?;
        if std::mem::replace(&mut seen[i], true) {
            return Err(format!("{name} given twice"));
        }
        out[i] = w;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        vec!["jawOpen".into(), "eyeBlink_L".into()]
    }

    fn parse(s: &str, policy: OutOfRange) -> Result<Vec<Vec<f32>>, String> {
        parse_vectors(s.as_bytes(), Path::new("w.json"), &names(), policy, &by_exact_name)
    }

    #[test]
    fn valid_weights_pass_and_extremes_are_refused_or_clamped() {
        assert_eq!(parse("[[0.5, -2], {\"eyeBlink_L\": 2}]", OutOfRange::Refuse).unwrap(), vec![vec![0.5, -2.0], vec![0.0, 2.0]]);
        let e = parse("[[0.5, 1e30]]", OutOfRange::Refuse).unwrap_err();
        assert_eq!(e, "w.json: weight vector 0, weight 1 (eyeBlink_L): weight 1e30 is outside [-2, 2] (pass --clamp-weights to clamp it)");
        assert_eq!(parse("[[0.5, 1e30]]", OutOfRange::Clamp).unwrap(), vec![vec![0.5, 2.0]]);
        assert_eq!(parse("[{\"jawOpen\": -5}]", OutOfRange::Clamp).unwrap(), vec![vec![-2.0, 0.0]]);
        let e = parse("[{\"jawOpen\": -5}]", OutOfRange::Refuse).unwrap_err();
        assert!(e.contains("weight vector 0, jawOpen") && e.contains("-5"), "{e}");
        // 1e300 is a finite f64 but not an f32: refused even when clamping.
        let e = parse("[[1e300, 0]]", OutOfRange::Clamp).unwrap_err();
        assert!(e.contains("not a finite number"), "{e}");
    }

    #[test]
    fn names_and_shapes_are_checked() {
        assert!(parse("[{\"nope\": 1}]", OutOfRange::Refuse).unwrap_err().contains("no blendshape nope"));
        assert!(parse("[[1]]", OutOfRange::Refuse).unwrap_err().contains("1 weights, the rig has 2"));
        assert!(parse("[[\"a\", 1]]", OutOfRange::Refuse).unwrap_err().contains("is not a number"));
        assert!(parse("{}", OutOfRange::Refuse).unwrap_err().contains("expected a list"));
        assert!(parse("[3]", OutOfRange::Refuse).unwrap_err().contains("expected a list or an object"));
        assert!(parse("[[1, 2", OutOfRange::Refuse).unwrap_err().contains("not valid JSON"));
    }

    #[test]
    fn check_weights_counts_clamps() {
        let mut w = vec![0.5, 3.0];
        assert_eq!(check_weights(&mut w, &names(), OutOfRange::Clamp, "x").unwrap(), 1);
        assert_eq!(w, vec![0.5, 2.0]);
        let mut w = vec![f32::NAN, 0.0];
        assert!(check_weights(&mut w, &names(), OutOfRange::Clamp, "x").unwrap_err().contains("x: jawOpen"));
    }
}
