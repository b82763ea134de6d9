//! `query`: polars SQL over a dataset's tables — `frames` (the frame parquet
//! files), `episodes` and `tasks` — printed as a table, or as CSV, JSON or a
//! parquet file. Scans are lazy, so a query reads only the columns and files it
//! needs.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use polars::prelude::*;
use polars::sql::SQLContext;

/// How the result is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Csv,
    Json,
    Parquet,
}

/// The tables a query can name, and the files behind them.
pub const TABLES: [(&str, &str); 3] =
    [("frames", "data/*/*.parquet"), ("episodes", "meta/episodes/*/*.parquet"), ("tasks", "meta/tasks.parquet")];

fn scan(dir: &Path, pattern: &str) -> Result<LazyFrame> {
    let path = dir.join(pattern);
    let text = path.to_str().with_context(|| format!("{}: not a UTF-8 path", path.display()))?;
    LazyFrame::scan_parquet(PlRefPath::new(text), ScanArgsParquet::default())
        .map_err(|e| anyhow::anyhow!("{}: cannot be scanned: {e}", path.display()))
}

/// Run `sql` over the dataset in `dir`.
pub fn run_query(dir: &Path, sql: &str) -> Result<DataFrame> {
    // Opening checks the layout and the schema version first.
    bricklay_schema::Dataset::open(dir)?;
    let mut ctx = SQLContext::new();
    for (name, pattern) in TABLES {
        ctx.register(name, scan(dir, pattern)?);
    }
    let lazy = ctx.execute(sql).map_err(|e| anyhow::anyhow!("query `{sql}`: {e}"))?;
    lazy.collect().map_err(|e| anyhow::anyhow!("query `{sql}`: {e}"))
}

/// Write `df` in `format`, to stdout or (required for parquet) to `output`.
pub fn write(df: &mut DataFrame, format: Format, output: Option<&PathBuf>) -> Result<()> {
    let mut sink: Box<dyn std::io::Write> = match output {
        Some(p) => Box::new(std::fs::File::create(p).with_context(|| format!("{}: cannot be written", p.display()))?),
        None if format == Format::Parquet => bail!("--format parquet needs --output FILE"),
        None => Box::new(std::io::stdout().lock()),
    };
    match format {
        Format::Table => writeln!(sink, "{df}")?,
        Format::Csv => CsvWriter::new(&mut sink).finish(df)?,
        Format::Json => JsonWriter::new(&mut sink).with_json_format(JsonFormat::Json).finish(df)?,
        Format::Parquet => {
            // Snappy, as the dataset's own files: readable without zstd.
            ParquetWriter::new(&mut sink).with_compression(ParquetCompression::Snappy).finish(df)?;
        }
    }
    Ok(())
}
