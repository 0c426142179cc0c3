//! The column layout of an RTKLIB `.pos` file, from its column header line.

use crate::error::At;
use crate::error::GnssError;

/// The time scale named by the first column label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TimeScale {
    /// GPS time (`GPST`).
    Gpst,
    /// UTC (`UTC`): GPS = UTC + leap seconds.
    Utc,
    /// Japan standard time (`JST`) = UTC + 9 h.
    Jst,
}

/// How positions are given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PositionForm {
    /// `latitude(deg) longitude(deg) height(m)`, σ `sdn sde sdu`, velocity `vn ve vu`.
    Llh,
    /// `x-ecef(m) y-ecef(m) z-ecef(m)`, σ `sdx sdy sdz sdxy sdyz sdzx`, velocity
    /// `vx-ecef vy-ecef vz-ecef` with `sdvx …`, rotated to ENU.
    Ecef,
}

/// Column indices (into the fields after the two time fields).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Layout {
    pub(crate) scale: TimeScale,
    pub(crate) form: PositionForm,
    /// Number of value columns after the time.
    pub(crate) columns: usize,
    /// lat lon h, or x y z.
    pub(crate) position: [usize; 3],
    pub(crate) q: usize,
    pub(crate) ns: usize,
    /// sdn sde sdu, or sdx sdy sdz.
    pub(crate) sigma: [usize; 3],
    /// sdne sdeu sdun, or sdxy sdyz sdzx (signed square roots of the covariances).
    pub(crate) sigma_cross: Option<[usize; 3]>,
    pub(crate) age: Option<usize>,
    pub(crate) ratio: Option<usize>,
    /// vn ve vu, or vx vy vz.
    pub(crate) velocity: Option<[usize; 3]>,
    /// sdvn sdve sdvu, or sdvx sdvy sdvz.
    pub(crate) velocity_sigma: Option<[usize; 3]>,
    /// sdvne sdveu sdvun, or sdvxy sdvyz sdvzx.
    pub(crate) velocity_sigma_cross: Option<[usize; 3]>,
    /// Header names, for messages.
    pub(crate) names: Vec<String>,
}

/// Column names of one position form, in [`Layout`] field order.
struct FormNames {
    position: [&'static str; 3],
    sigma: [&'static str; 3],
    sigma_cross: [&'static str; 3],
    velocity: [&'static str; 3],
    velocity_sigma: [&'static str; 3],
    velocity_sigma_cross: [&'static str; 3],
}

const LLH: FormNames = FormNames {
    position: ["latitude", "longitude", "height"],
    sigma: ["sdn", "sde", "sdu"],
    sigma_cross: ["sdne", "sdeu", "sdun"],
    velocity: ["vn", "ve", "vu"],
    velocity_sigma: ["sdvn", "sdve", "sdvu"],
    velocity_sigma_cross: ["sdvne", "sdveu", "sdvun"],
};

const ECEF: FormNames = FormNames {
    position: ["x-ecef", "y-ecef", "z-ecef"],
    sigma: ["sdx", "sdy", "sdz"],
    sigma_cross: ["sdxy", "sdyz", "sdzx"],
    velocity: ["vx-ecef", "vy-ecef", "vz-ecef"],
    velocity_sigma: ["sdvx", "sdvy", "sdvz"],
    velocity_sigma_cross: ["sdvxy", "sdvyz", "sdvzx"],
};

/// Whether a `%` line (without the `%`) is the column header: its first word is a time
/// scale label followed by further column names.
pub(crate) fn is_column_header(rest: &str) -> bool {
    let mut words = rest.split_whitespace();
    matches!(words.next(), Some("GPST" | "UTC" | "JST")) && words.next().is_some()
}

/// Name without the unit suffix, and the unit: `latitude(deg)` → (`latitude`, `deg`).
fn split_unit(word: &str) -> (&str, &str) {
    match word.split_once('(') {
        Some((name, unit)) => (name, unit.strip_suffix(')').unwrap_or(unit)),
        None => (word, ""),
    }
}

/// Parse the column header line (its text after `%`).
pub(crate) fn parse_header(at: At<'_>, rest: &str) -> Result<Layout, GnssError> {
    let mut words = rest.split_whitespace();
    let scale = match words.next() {
        Some("GPST") => TimeScale::Gpst,
        Some("UTC") => TimeScale::Utc,
        Some("JST") => TimeScale::Jst,
        other => {
            return Err(at.header(format!(
                "column header: time label `{}` is not GPST, UTC or JST",
                other.unwrap_or("")
            )));
        }
    };
    let words: Vec<&str> = words.collect();
    let names: Vec<String> = words.iter().map(|w| split_unit(w).0.to_string()).collect();
    let find = |name: &str| names.iter().position(|n| n == name);
    let unsupported = |what: &str| {
        at.header(format!(
            "column header: {what} is not supported; write the solution as \
             latitude(deg)/longitude(deg)/height(m) or x-ecef(m)"
        ))
    };
    if let Some(i) = find("latitude") {
        let unit = split_unit(words[i]).1;
        if unit != "deg" {
            return Err(unsupported(&format!(
                "the latitude form `{}` (degrees-minutes-seconds)",
                words[i]
            )));
        }
    }
    if find("e-baseline").is_some() {
        return Err(unsupported("the ENU baseline form `e-baseline(m)`"));
    }
    let (form, names_of) = if find("latitude").is_some() {
        (PositionForm::Llh, &LLH)
    } else if find("x-ecef").is_some() {
        (PositionForm::Ecef, &ECEF)
    } else {
        return Err(unsupported(&format!(
            "a layout without latitude(deg) or x-ecef(m) (`{}`)",
            crate::error::clip(rest.trim())
        )));
    };
    let one = |name: &str| {
        find(name).ok_or_else(|| at.header(format!("column header: column `{name}` missing")))
    };
    let required = |wanted: [&str; 3]| -> Result<[usize; 3], GnssError> {
        Ok([one(wanted[0])?, one(wanted[1])?, one(wanted[2])?])
    };
    // All three or none.
    let optional = |wanted: [&str; 3]| -> Result<Option<[usize; 3]>, GnssError> {
        match wanted.iter().filter(|n| find(n).is_some()).count() {
            0 => Ok(None),
            3 => required(wanted).map(Some),
            _ => Err(at.header(format!(
                "column header: columns `{}` must be all present or all absent",
                wanted.join(" ")
            ))),
        }
    };
    let layout = Layout {
        scale,
        form,
        columns: names.len(),
        position: required(names_of.position)?,
        q: one("Q")?,
        ns: one("ns")?,
        sigma: required(names_of.sigma)?,
        sigma_cross: optional(names_of.sigma_cross)?,
        age: find("age"),
        ratio: find("ratio"),
        velocity: optional(names_of.velocity)?,
        velocity_sigma: optional(names_of.velocity_sigma)?,
        velocity_sigma_cross: optional(names_of.velocity_sigma_cross)?,
        names,
    };
    Ok(layout)
}

#[cfg(test)]
mod tests {
    use super::*;

    const AT: At<'static> = At {
        file: "x.pos",
        line: 3,
    };

    #[test]
    fn drive_header_layout() {
        let h = "  GPST            latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) sdne(m) sdeu(m) sdun(m)  age(s) ratio vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun";
        assert!(is_column_header(h));
        let l = parse_header(AT, h).unwrap();
        assert_eq!(l.form, PositionForm::Llh);
        assert_eq!(l.columns, 22);
        assert_eq!(l.position, [0, 1, 2]);
        assert_eq!((l.q, l.ns), (3, 4));
        assert_eq!(l.sigma, [5, 6, 7]);
        assert_eq!(l.velocity, Some([13, 14, 15]));
        assert_eq!(l.velocity_sigma, Some([16, 17, 18]));
    }

    #[test]
    fn unsupported_forms_are_refused_by_name() {
        let dms = "  GPST latitude(d'\") longitude(d'\") height(m) Q ns sdn(m) sde(m) sdu(m)";
        let e = parse_header(AT, dms).unwrap_err().to_string();
        assert!(
            e.contains("latitude(d'\")") && e.contains("not supported"),
            "{e}"
        );
        let enu = "  GPST e-baseline(m) n-baseline(m) u-baseline(m) Q ns sde(m) sdn(m) sdu(m)";
        let e = parse_header(AT, enu).unwrap_err().to_string();
        assert!(e.contains("e-baseline"), "{e}");
        let partial =
            "  GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) vn(m/s)";
        let e = parse_header(AT, partial).unwrap_err().to_string();
        assert!(e.contains("all present"), "{e}");
        assert!(!is_column_header(" program   : RTKLIB ver.2.4.3"));
    }
}
