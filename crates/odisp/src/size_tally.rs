//! What the size check (`odisp_core::size_check`) did over a run's pairs, for reports.

use odisp_core::size_check::SizeOutcome;

/// What the size check did over a run's pairs.
#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct SizeTally {
    /// Pairs the check ran on (their rig's baseline known).
    pub pairs: usize,
    pub removed: usize,
    pub rematched: usize,
}

impl SizeTally {
    pub fn add(&mut self, o: Option<SizeOutcome>) {
        if let Some(o) = o {
            self.pairs += 1;
            self.removed += o.removed;
            self.rematched += o.rematched;
        }
    }

    /// One line for the report, where the check ran on at least one pair.
    pub fn line(&self, pairs: usize) -> Option<String> {
        (self.pairs > 0).then(|| {
            let n = |k: usize| if k == 1 { "" } else { "s" };
            format!(
                "size check (the rig's baseline known for {} of {pairs} pair{}): {} detection{} \
                 removed, {} given a new disparity (--no-size-check keeps them as found)",
                self.pairs,
                n(pairs),
                self.removed,
                n(self.removed),
                self.rematched
            )
        })
    }
}
