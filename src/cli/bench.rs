//! `rpb bench [CONFIG]`: the suite of timings → [`run_all`] (and, with the paper's sizes,
//! the mountain config's epochs) → tables, the host's share of the CPU time, and bench.csv.

use super::{BenchArgs, emit};
use crate::experiment::bench::host::{CpuTimes, steal_line};
use crate::experiment::bench::{
    Suite, csv_bytes, epochs_summary, is_bench_csv, run_all, run_epochs, table, table_rows,
};
use crate::experiment::config::Overrides;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::layout;
use crate::experiment::io::output_file::{create_out_folder, prepare_file_output};
use crate::experiment::io::{read_config, write_own_file};

pub(super) fn run(a: BenchArgs) -> Result<()> {
    let suite = match &a.config {
        Some(c) => Suite::from_experiment(&read_config(c, &Overrides::default())?)
            .map_err(|e| Error::input(e, "check the [data] section"))?,
        None => Suite::paper_default(),
    };
    let dir = a.out.unwrap_or_else(layout::runs_root);
    let path = dir.join(layout::bench::CSV);
    prepare_file_output(&path, "a bench.csv", is_bench_csv)?;
    let before = CpuTimes::now();
    let mut rows = run_all(&suite);
    emit(&table(&suite, &rows))?;
    if a.config.is_none() {
        // The paper's larger experiment, end to end the slowest config: its epoch time.
        let mountain = Suite::mountain();
        let label = "mountain config";
        let more = run_epochs(&mountain, label);
        emit(&table_rows(&more))?;
        emit(&epochs_summary(&mountain, label, &more))?;
        rows.extend(more);
        // Equations plants: the robots as equations beside the built-in ones, the cart-pole.
        let equations = crate::experiment::bench::equations::rows();
        emit(&table_rows(&equations))?;
        rows.extend(equations);
    }
    emit(&steal_line(before, CpuTimes::now()))?;
    create_out_folder(&dir)?;
    write_own_file(&path, &csv_bytes(&rows)?, "a bench.csv", is_bench_csv)?;
    emit(&format!("wrote {}\n", path.display()))?;
    Ok(())
}
