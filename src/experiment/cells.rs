//! Selecting cells: `--only` keys and filters, the cells still to do, and the time they take.

use super::common::{config_err, parse_level, parse_method, Result, RANDOM};
use super::protocol::{Cell, Plan};
use super::results::Row;
use crate::env::babyai::Level;
use crate::model::Method;
use std::collections::BTreeMap;

/// Which cells to run: explicit `LEVEL:METHOD:SEED` keys, or filters (all `None`: every cell).
#[derive(Clone, Debug, Default)]
pub struct CellFilter {
    pub only: Option<Vec<String>>,
    pub levels: Option<Vec<String>>,
    pub methods: Option<Vec<String>>,
    pub seeds: Option<Vec<u64>>,
}

impl CellFilter {
    /// The plan's cells this filter keeps; names that match nothing in the plan are errors.
    pub fn select(&self, plan: &Plan) -> Result<Vec<Cell>> {
        let levels = self
            .levels
            .as_ref()
            .map(|v| v.iter().map(|l| parse_level(l)).collect::<Result<Vec<_>>>())
            .transpose()?;
        let methods = self
            .methods
            .as_ref()
            .map(|v| {
                v.iter()
                    .map(|m| parse_method(m).map(|x| x.map_or(RANDOM, Method::name)))
                    .collect::<Result<Vec<_>>>()
            })
            .transpose()?;
        if let Some(ls) = &levels {
            if let Some(l) = ls.iter().find(|l| !plan.levels.contains(l)) {
                return Err(config_err(format!(
                    "--levels {}: not a level of the protocol",
                    l.short_name()
                )));
            }
        }
        if let Some(ms) = &methods {
            if let Some(m) = ms
                .iter()
                .find(|m| !plan.cells.iter().any(|c| c.method_name() == **m))
            {
                return Err(config_err(format!(
                    "--methods {m}: not a method of the protocol"
                )));
            }
        }
        let only = self
            .only
            .as_ref()
            .map(|keys| {
                keys.iter()
                    .map(|k| {
                        let parts: Vec<&str> = k.split(':').collect();
                        let [l, m, s] = parts.as_slice() else {
                            return Err(config_err(format!(
                                "--only {k}: expected LEVEL:METHOD:SEED"
                            )));
                        };
                        let cell = Cell {
                            level: parse_level(l)?,
                            method: parse_method(m)?,
                            seed: s.parse().map_err(|_| {
                                config_err(format!("--only {k}: '{s}' is not a seed"))
                            })?,
                        };
                        if !plan.cells.contains(&cell) {
                            return Err(config_err(format!(
                                "--only {k}: not a cell of the protocol"
                            )));
                        }
                        Ok(cell)
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .transpose()?;
        Ok(plan
            .cells
            .iter()
            .copied()
            .filter(|c| only.as_ref().is_none_or(|o| o.contains(c)))
            .filter(|c| levels.as_ref().is_none_or(|l| l.contains(&c.level)))
            .filter(|c| {
                methods
                    .as_ref()
                    .is_none_or(|m| m.contains(&c.method_name()))
            })
            .filter(|c| self.seeds.as_ref().is_none_or(|s| s.contains(&c.seed)))
            .collect())
    }
}

/// The cells of `cells` without a row of their (level, method, seed, protocol hash).
pub fn pending(plan: &Plan, cells: &[Cell], rows: &[Row]) -> Vec<Cell> {
    let hashes: BTreeMap<Level, String> = plan.levels.iter().map(|&l| (l, plan.hash(l))).collect();
    cells
        .iter()
        .copied()
        .filter(|c| !rows.iter().any(|r| r.matches(c, &hashes[&c.level])))
        .collect()
}

/// A guess of a cell's wall time from finished rows: the mean over rows of the same level and
/// method, else of the same method, else (for a trained method) of trained methods on the same
/// level, else of any trained method; `None` when no row helps.
pub fn estimate_seconds(cell: &Cell, rows: &[Row]) -> Option<f64> {
    let total = |r: &Row| r.train.as_ref().map_or(0.0, |t| t.seconds) + r.eval_seconds;
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let m = cell.method_name();
    let level = cell.level;
    let pick = |f: &dyn Fn(&Row) -> bool| mean(rows.iter().filter(|r| f(r)).map(total).collect());
    let trained = cell.method.is_some();
    pick(&|r| r.method == m && r.level == level)
        .or_else(|| pick(&|r| r.method == m))
        .or_else(|| {
            trained
                .then(|| pick(&|r| r.train.is_some() && r.level == level))
                .flatten()
        })
        .or_else(|| trained.then(|| pick(&|r| r.train.is_some())).flatten())
}
