//! The files of a comparison folder: compare.md, compare.csv (one row per controller),
//! aggregate.csv and per_seed.csv (statistics over seeds), scenarios.csv, and each
//! controller's trajectory files and metrics.

use super::Comparison;
use crate::experiment::error::Result;
use crate::experiment::eval::TestSetup;
use crate::experiment::io::layout;
use crate::experiment::io::schema::{
    COMPARE_KEY, COMPARE_VARIANT, write_rollouts, write_scenarios,
};
use crate::experiment::io::{OutputDir, write_atomic, write_csv, write_json};
use crate::experiment::text::num;
use std::path::Path;

impl Comparison {
    /// Writes every file of the comparison into `dir` (not committed here): `markdown` as
    /// compare.md, the tables, the scenarios of `setup`, and the trajectories with
    /// `precision` significant digits.
    pub fn write(
        &self,
        dir: &OutputDir,
        markdown: &str,
        setup: &TestSetup,
        precision: usize,
    ) -> Result<()> {
        write_atomic(&dir.file(layout::comparison::TABLE_MD), markdown.as_bytes())?;
        self.write_csv(&dir.file(layout::comparison::TABLE_CSV))?;
        write_scenarios(&dir.file(layout::evaluation::SCENARIOS), &setup.set)?;
        if self.has_seeds() {
            self.write_seed_csvs(dir.path())?;
        }
        for g in &self.groups {
            write_rollouts(
                dir.path(),
                &format!("_{}", g.label),
                &setup.plant,
                &setup.exp.signals,
                &setup.exp.loss,
                &g.trajectories,
                precision,
            )?;
            if let [(_, m)] = g.members.as_slice() {
                write_json(&dir.file(&format!("metrics_{}.json", g.label)), m)?;
            }
        }
        Ok(())
    }

    /// compare.csv: one row per controller — its label, its variant (base, bpb, rpb) — and
    /// every metric as a column (the mean over seeds).
    pub(crate) fn write_csv(&self, path: &Path) -> anyhow::Result<()> {
        let Some((_, first)) = self.groups.first().and_then(|g| g.members.first()) else {
            return Ok(());
        };
        let names: Vec<&str> = first.rows().iter().map(|(k, _)| *k).collect();
        let mut header = vec![COMPARE_KEY, COMPARE_VARIANT];
        header.extend(&names);
        let rows: Vec<Vec<String>> = self
            .groups
            .iter()
            .map(|g| {
                let mut r = vec![g.label.clone(), g.variant.name().to_string()];
                r.extend(
                    names
                        .iter()
                        .map(|k| g.stats(k).map_or(String::new(), |s| num(s.mean))),
                );
                r
            })
            .collect();
        write_csv(path, &header, &rows)
    }

    /// aggregate.csv (controller, metric, n, mean, std, min, max, ci95_low, ci95_high) and
    /// per_seed.csv (controller, seed, metric, value), long format.
    pub(crate) fn write_seed_csvs(&self, dir: &Path) -> anyhow::Result<()> {
        let Some((_, first)) = self.groups.first().and_then(|g| g.members.first()) else {
            return Ok(());
        };
        let names: Vec<&str> = first.rows().iter().map(|(k, _)| *k).collect();
        let mut agg = Vec::new();
        let mut per = Vec::new();
        for g in &self.groups {
            for name in &names {
                if let Some(s) = g.stats(name) {
                    agg.push(vec![
                        g.label.clone(),
                        name.to_string(),
                        s.n.to_string(),
                        num(s.mean),
                        num(s.std),
                        num(s.min),
                        num(s.max),
                        num(s.ci95.0),
                        num(s.ci95.1),
                    ]);
                }
            }
            for (seed, m) in &g.members {
                for (name, v) in m.rows() {
                    if let Some(v) = v {
                        per.push(vec![
                            g.label.clone(),
                            seed.map_or(String::new(), |s| s.to_string()),
                            name.to_string(),
                            num(v),
                        ]);
                    }
                }
            }
        }
        write_csv(
            &dir.join(layout::comparison::AGGREGATE),
            &[
                COMPARE_KEY,
                "metric",
                "n",
                "mean",
                "std",
                "min",
                "max",
                "ci95_low",
                "ci95_high",
            ],
            &agg,
        )?;
        write_csv(
            &dir.join(layout::comparison::PER_SEED),
            &[COMPARE_KEY, "seed", "metric", "value"],
            &per,
        )
    }
}
