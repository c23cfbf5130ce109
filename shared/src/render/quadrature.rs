//! Gauss–Legendre rules mapped to [0, 1].

use crate::profile::special::gauss_legendre;

/// A Gauss–Legendre rule on [0, 1].
pub(crate) struct GaussLegendre {
    nodes: Vec<(f64, f64)>,
}

impl GaussLegendre {
    pub(crate) fn new(n: usize) -> Self {
        let (x, w) = gauss_legendre(n);
        Self {
            nodes: x
                .iter()
                .zip(&w)
                .map(|(x, w)| (0.5 * (x + 1.0), 0.5 * w))
                .collect(),
        }
    }

    /// (node, weight) pairs on [0, 1]; weights sum to 1.
    pub(crate) fn unit_interval(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.nodes.iter().copied()
    }
}
