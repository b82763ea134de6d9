//! Small helpers around arrow/parquet: write one record batch as a complete file
//! (under a temporary name, renamed when done), read a file or one row group back
//! (each footer parsed once), and take typed
//! columns out of a batch with errors that name the file and the column.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use arrow::array::{Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
use parquet::arrow::arrow_reader::{ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;

use crate::error::{Result, SchemaError};

/// Writer settings shared by every parquet file of a dataset. The PNG bytes of
/// the depth images are stored as they are: already deflated, each one unique.
pub fn writer_properties() -> WriterProperties {
    let png = ColumnPath::new(vec![crate::features::DEPTH_MM.to_string(), "bytes".to_string()]);
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_created_by("bricklay".to_string())
        .set_column_compression(png.clone(), Compression::UNCOMPRESSED)
        .set_column_dictionary_enabled(png, false)
        .build()
}

/// Write `batch` as one complete parquet file at `path`.
pub fn write_batch(path: &Path, batch: &RecordBatch) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| SchemaError::io(dir, e))?;
    }
    let tmp = crate::files::Temporary::beside(path);
    let file = File::create(tmp.path()).map_err(|e| SchemaError::io(tmp.path(), e))?;
    let mut w = ArrowWriter::try_new(file, batch.schema(), Some(writer_properties()))
        .map_err(|e| SchemaError::parquet(path, e))?;
    w.write(batch).map_err(|e| SchemaError::parquet(path, e))?;
    w.close().map_err(|e| SchemaError::parquet(path, e))?;
    tmp.commit(path)
}

/// The most rows [`read_all`] reads from one file.
pub const MAX_TABLE_ROWS: u64 = 10_000_000;

/// Read every row of a parquet file as one batch; at most [`MAX_TABLE_ROWS`] rows.
pub fn read_all(path: &Path) -> Result<RecordBatch> {
    read_all_limited(path, MAX_TABLE_ROWS)
}

/// Refuse a footer whose row groups claim more than `max_rows` rows in all (or
/// a negative count), before any row is decoded: the counts decide allocations.
pub fn check_rows(path: &Path, metadata: &parquet::file::metadata::ParquetMetaData, max_rows: u64) -> Result<u64> {
    let mut total: u64 = 0;
    for (i, rg) in metadata.row_groups().iter().enumerate() {
        let rows = u64::try_from(rg.num_rows()).map_err(|_| {
            SchemaError::invalid(path, "row groups", format!("row group {i} claims {} rows", rg.num_rows()))
        })?;
        total = total.saturating_add(rows);
    }
    if total > max_rows {
        return Err(SchemaError::invalid(
            path,
            "row groups",
            format!("claim {total} rows; at most {max_rows} allowed here"),
        ));
    }
    Ok(total)
}

/// Refuse a footer whose column chunks do not lie inside the file: a negative
/// offset or size (on which the parquet reader asserts and panics, found by the
/// `parquet_tables` fuzz target) or one that ends past the file's `file_len`
/// bytes.
pub fn check_column_chunks(
    path: &Path,
    metadata: &parquet::file::metadata::ParquetMetaData,
    file_len: u64,
) -> Result<()> {
    for (i, rg) in metadata.row_groups().iter().enumerate() {
        for (c, col) in rg.columns().iter().enumerate() {
            let start = col.dictionary_page_offset().unwrap_or_else(|| col.data_page_offset());
            let len = col.compressed_size();
            let end = u64::try_from(start).ok().zip(u64::try_from(len).ok()).and_then(|(s, l)| s.checked_add(l));
            if !end.is_some_and(|end| end <= file_len) {
                return Err(SchemaError::invalid(
                    path,
                    "column chunks",
                    format!(
                        "row group {i} column {c} ({}) claims bytes {start} + {len}; the file has {file_len}",
                        col.column_path()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Runs the parquet decoder on `path`'s pages, turning a panic inside it into an
/// error naming the file: the parquet crate asserts on some malformed pages
/// (an RLE run header longer than 10 varint bytes panics in
/// `BitReader::get_vlq_int`, a `parquet_tables` fuzz finding), and a damaged
/// file must not abort `validate` or the trainer.
fn decoding<T>(path: &Path, f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".into());
        Err(SchemaError::invalid(path, "pages", format!("the parquet decoder failed on malformed data: {why}")))
    })
}

fn file_len(path: &Path, file: &File) -> Result<u64> {
    file.metadata().map(|m| m.len()).map_err(|e| SchemaError::io(path, e))
}

/// Read every row of a parquet file of at most `max_rows` rows as one batch.
pub fn read_all_limited(path: &Path, max_rows: u64) -> Result<RecordBatch> {
    let file = crate::bounded::open_regular(path)?;
    let len = file_len(path, &file)?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| SchemaError::parquet(path, e))?;
    check_rows(path, builder.metadata(), max_rows)?;
    check_column_chunks(path, builder.metadata(), len)?;
    let schema = builder.schema().clone();
    let reader = builder.build().map_err(|e| SchemaError::parquet(path, e))?;
    let batches: Vec<RecordBatch> =
        decoding(path, || reader.collect::<std::result::Result<_, _>>().map_err(|e| SchemaError::arrow(path, e)))?;
    arrow::compute::concat_batches(&schema, &batches).map_err(|e| SchemaError::arrow(path, e))
}

/// Parsed parquet footers, each file's read once and shared by clones. A data
/// file holds one row group per episode and its footer grows with them (8 MB
/// for the paper preset's 6,000 episodes), so parsing it again for every row
/// group read would make reading all episodes quadratic. Files are assumed not
/// to change while cached (a complete dataset's files do not).
#[derive(Debug, Clone, Default)]
pub struct Footers(Arc<Mutex<HashMap<PathBuf, ArrowReaderMetadata>>>);

impl Footers {
    /// Read one row group of a parquet file as one batch; it must hold
    /// `expected_rows` rows (checked before anything is decoded).
    pub fn read_row_group(&self, path: &Path, row_group: usize, expected_rows: u64) -> Result<RecordBatch> {
        let file = crate::bounded::open_regular(path)?;
        let footer = {
            let mut cached = self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            match cached.get(path) {
                Some(footer) => footer.clone(),
                None => {
                    let footer = ArrowReaderMetadata::load(&file, ArrowReaderOptions::default())
                        .map_err(|e| SchemaError::parquet(path, e))?;
                    check_column_chunks(path, footer.metadata(), file_len(path, &file)?)?;
                    cached.insert(path.to_path_buf(), footer.clone());
                    footer
                }
            }
        };
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(file, footer);
        let groups = builder.metadata().num_row_groups();
        if row_group >= groups {
            return Err(SchemaError::invalid(
                path,
                "row groups",
                format!("has {groups}, row group {row_group} was asked for"),
            ));
        }
        let claimed = builder.metadata().row_group(row_group).num_rows();
        if claimed < 0 || claimed as u64 != expected_rows {
            return Err(SchemaError::invalid(
                path,
                "row groups",
                format!("row group {row_group} has {claimed} rows, {expected_rows} expected"),
            ));
        }
        let rows = (claimed as usize).max(1);
        let schema = builder.schema().clone();
        let reader = builder
            .with_row_groups(vec![row_group])
            .with_batch_size(rows)
            .build()
            .map_err(|e| SchemaError::parquet(path, e))?;
        let batches: Vec<RecordBatch> =
            decoding(path, || reader.collect::<std::result::Result<_, _>>().map_err(|e| SchemaError::arrow(path, e)))?;
        arrow::compute::concat_batches(&schema, &batches).map_err(|e| SchemaError::arrow(path, e))
    }
}

/// A column of `batch` downcast to the array type `A`.
pub fn column<'a, A: Array + 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a A> {
    let col = batch.column_by_name(name).ok_or_else(|| SchemaError::invalid(path, name, "column is missing"))?;
    col.as_any().downcast_ref::<A>().ok_or_else(|| {
        SchemaError::invalid(path, name, format!("has type {}, expected {}", col.data_type(), expected_type::<A>()))
    })
}

/// The arrow type an array type `A` holds, as arrow names it (`Int64`,
/// `Utf8`, `FixedSizeList`), not as Rust spells the type.
fn expected_type<A: Array + 'static>() -> String {
    let full = std::any::type_name::<A>();
    let last = |path: &str| path.rsplit("::").next().unwrap_or(path).to_string();
    if full.contains("StringType") {
        return "Utf8".into();
    }
    if full.contains("BinaryType") {
        return "Binary".into();
    }
    match full.split_once('<') {
        // `arrow_array::array::primitive_array::PrimitiveArray<arrow_array::types::Int64Type>`
        Some((_, inner)) => last(inner.trim_end_matches('>')).trim_end_matches("Type").to_string(),
        None => last(full).trim_end_matches("Array").to_string(),
    }
}

/// A `fixed_size_list<float32>[N]` column as rows of `N` floats.
pub fn vector_column<const N: usize>(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<[f32; N]>> {
    let list: &FixedSizeListArray = column(batch, name, path)?;
    if list.value_length() as usize != N {
        return Err(SchemaError::invalid(
            path,
            name,
            format!("has {} entries per row, expected {N}", list.value_length()),
        ));
    }
    let values = list
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| SchemaError::invalid(path, name, "entries are not float32"))?;
    let v = values.values();
    let offset = list.offset() * N;
    Ok((0..list.len()).map(|i| std::array::from_fn(|j| v[offset + i * N + j])).collect())
}

/// Build a `fixed_size_list<float32>[N]` column from rows.
pub fn vector_array<const N: usize>(rows: &[[f32; N]]) -> ArrayRef {
    let values = Float32Array::from_iter_values(rows.iter().flatten().copied());
    let field = Arc::new(arrow::datatypes::Field::new("item", arrow::datatypes::DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(field, N as i32, Arc::new(values), None))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wrong_column_type_is_named_as_arrow_names_it() {
        use arrow::array::{FixedSizeListArray, Int64Array, StringArray};
        assert_eq!(expected_type::<Int64Array>(), "Int64");
        assert_eq!(expected_type::<Float32Array>(), "Float32");
        assert_eq!(expected_type::<StringArray>(), "Utf8");
        assert_eq!(expected_type::<FixedSizeListArray>(), "FixedSizeList");
    }
    use arrow::array::Int64Array;
    use arrow::datatypes::{DataType, Field, Schema};
    use parquet::file::metadata::{ColumnChunkMetaDataBuilder, ParquetMetaData, RowGroupMetaData};

    /// A file of `groups` row groups, group `g` holding the values `g·10 .. g·10 + g + 1`.
    fn write_groups(path: &Path, groups: i64) {
        let schema = Arc::new(Schema::new(vec![Field::new("v", DataType::Int64, false)]));
        let file = File::create(path).unwrap();
        let mut w = ArrowWriter::try_new(file, schema.clone(), Some(writer_properties())).unwrap();
        for g in 0..groups {
            let values = Int64Array::from_iter_values(g * 10..g * 10 + g + 1);
            w.write(&RecordBatch::try_new(schema.clone(), vec![Arc::new(values)]).unwrap()).unwrap();
            w.flush().unwrap();
        }
        w.close().unwrap();
    }

    /// Every row group read through one shared cache (in any order, from clones)
    /// is the group that was written; a group past the end names the count.
    #[test]
    fn row_groups_read_through_a_shared_footer_cache() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        write_groups(&a, 5);
        write_groups(&b, 3);
        let footers = Footers::default();
        let clone = footers.clone();
        for (i, (path, g)) in [(&a, 4), (&b, 2), (&a, 0), (&b, 1), (&a, 3), (&a, 4)].into_iter().enumerate() {
            let reader = if i % 2 == 0 { &footers } else { &clone };
            let batch = reader.read_row_group(path, g as usize, g as u64 + 1).unwrap();
            let v: &Int64Array = column(&batch, "v", path).unwrap();
            assert_eq!(v.values().to_vec(), (g * 10..g * 10 + g + 1).collect::<Vec<i64>>(), "{path:?} {g}");
        }
        assert_eq!(footers.0.lock().unwrap().len(), 2, "one footer per file");
        let e = footers.read_row_group(&b, 3, 4).unwrap_err().to_string();
        assert!(e.contains("has 3") && e.contains("row group 3"), "{e}");
        // A row group is read only with the row count the caller expects.
        let e = footers.read_row_group(&b, 2, 1_000_000_000).unwrap_err().to_string();
        assert!(e.contains("row group 2 has 3 rows, 1000000000 expected"), "{e}");
        let e = read_all_limited(&a, 14).unwrap_err().to_string();
        assert!(e.contains("claim 15 rows; at most 14"), "{e}");
        assert_eq!(read_all_limited(&a, 15).unwrap().num_rows(), 15);
    }

    /// A footer whose column chunk has a negative offset or size, or ends past
    /// the file, is refused with the row group, column and bytes named (the
    /// parquet reader itself asserts on negative values and panics: a
    /// `parquet_tables` fuzz finding); the real footer passes.
    #[test]
    fn column_chunks_outside_the_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.parquet");
        write_groups(&path, 2);
        let len = std::fs::metadata(&path).unwrap().len();
        let file = File::open(&path).unwrap();
        let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::default()).unwrap().metadata().as_ref().clone();
        check_column_chunks(&path, &meta, len).unwrap();
        let e = check_column_chunks(&path, &meta, 10).unwrap_err().to_string();
        assert!(e.contains("row group 0 column 0 (\"v\") claims bytes 4 + ") && e.contains("the file has 10"), "{e}");
        let patched = |f: &dyn Fn(ColumnChunkMetaDataBuilder) -> ColumnChunkMetaDataBuilder| {
            let groups: Vec<RowGroupMetaData> = meta
                .row_groups()
                .iter()
                .map(|rg| {
                    let cols = rg.columns().iter().map(|c| f(c.clone().into_builder()).build().unwrap()).collect();
                    rg.clone().into_builder().set_column_metadata(cols).build().unwrap()
                })
                .collect();
            ParquetMetaData::new(meta.file_metadata().clone(), groups)
        };
        for (what, bad) in [
            ("offset", patched(&|b| b.set_dictionary_page_offset(None).set_data_page_offset(-4))),
            ("size", patched(&|b| b.set_total_compressed_size(-1))),
            ("overflow", patched(&|b| b.set_dictionary_page_offset(None).set_data_page_offset(i64::MAX))),
        ] {
            let e = check_column_chunks(&path, &bad, len).unwrap_err().to_string();
            assert!(e.contains("column chunks") && e.contains("row group 0 column 0"), "{what}: {e}");
        }
    }
}
