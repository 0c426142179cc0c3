//! χ² quantiles for the innovation gate.
//!
//! The χ² distribution with k degrees of freedom has the CDF P(k/2, x/2), the regularized lower
//! incomplete gamma function, evaluated here by its series (x < a + 1) or its continued fraction
//! (Numerical Recipes §6.2, modified Lentz), with ln Γ by the Lanczos approximation (g = 7,
//! 9 terms, relative error < 1e-15). The quantile is found by bisection to the last bits; it is
//! computed once per configuration, not per update.

/// ln Γ(x) for x > 0 (Lanczos, g = 7, n = 9).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularized lower incomplete gamma function P(a, x) = γ(a, x)/Γ(a), a > 0, x ≥ 0.
pub fn regularized_lower_gamma(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let ln_pre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        // Series: γ(a, x) = e^{−x} x^a Σ x^n / (a (a + 1) … (a + n)).
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut ap = a;
        for _ in 0..1000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        (sum * ln_pre.exp()).min(1.0)
    } else {
        // Continued fraction for Γ(a, x) (modified Lentz).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - ln_pre.exp() * h).max(0.0)
    }
}

/// CDF of the χ² distribution with `dof` degrees of freedom at `x`.
pub fn chi2_cdf(x: f64, dof: usize) -> f64 {
    regularized_lower_gamma(0.5 * dof as f64, 0.5 * x)
}

/// The χ² quantile: the x with CDF(x) = `p` for `dof` ≥ 1 degrees of freedom, 0 < p < 1.
/// Returns NaN outside that domain.
pub fn chi2_quantile(p: f64, dof: usize) -> f64 {
    if !(p > 0.0 && p < 1.0) || dof == 0 {
        return f64::NAN;
    }
    let mut hi = dof as f64 + 10.0;
    while chi2_cdf(hi, dof) < p {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if chi2_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_the_published_table() {
        // Published χ² critical values (e.g. NIST/SEMATECH e-Handbook, table 1.3.6.7.4, and
        // standard tables for 99.99 %), rounded to 3 decimals.
        let table: [(f64, [f64; 6]); 3] = [
            (0.99, [6.635, 9.210, 11.345, 13.277, 15.086, 16.812]),
            (0.999, [10.828, 13.816, 16.266, 18.467, 20.515, 22.458]),
            (0.9999, [15.137, 18.421, 21.108, 23.513, 25.745, 27.856]),
        ];
        for (p, row) in table {
            for (k, want) in row.iter().enumerate() {
                let got = chi2_quantile(p, k + 1);
                assert!((got - want).abs() < 6e-4, "p {p} dof {} {got}", k + 1);
            }
        }
    }

    #[test]
    fn closed_forms_agree() {
        // dof 2: CDF = 1 − e^{−x/2}, so the quantile is −2 ln(1 − p).
        for p in [0.5, 0.9, 0.999, 0.999_999] {
            let q = chi2_quantile(p, 2);
            assert!((q + 2.0 * (1.0 - p).ln()).abs() < 1e-9 * q, "{p}");
        }
        // Γ(n) = (n − 1)!, Γ(1/2) = √π.
        assert!((ln_gamma(6.0) - 120f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
        assert!(chi2_quantile(1.0, 3).is_nan() && chi2_quantile(0.5, 0).is_nan());
    }
}
