//! Small helpers around arrow/parquet: write one record batch as a complete file
//! (under a temporary name, renamed when done), read a file back, and take typed
//! columns out of a batch with errors that name the file and the column.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;

use crate::error::{Result, SchemaError};
use crate::paths::temporary;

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
    let tmp = temporary(path);
    let file = File::create(&tmp).map_err(|e| SchemaError::io(&tmp, e))?;
    let mut w = ArrowWriter::try_new(file, batch.schema(), Some(writer_properties()))
        .map_err(|e| SchemaError::parquet(path, e))?;
    w.write(batch).map_err(|e| SchemaError::parquet(path, e))?;
    w.close().map_err(|e| SchemaError::parquet(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| SchemaError::io(path, e))
}

/// Read every row of a parquet file as one batch.
pub fn read_all(path: &Path) -> Result<RecordBatch> {
    let file = File::open(path).map_err(|e| SchemaError::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| SchemaError::parquet(path, e))?;
    let schema = builder.schema().clone();
    let reader = builder.build().map_err(|e| SchemaError::parquet(path, e))?;
    let batches: Vec<RecordBatch> =
        reader.collect::<std::result::Result<_, _>>().map_err(|e| SchemaError::arrow(path, e))?;
    arrow::compute::concat_batches(&schema, &batches).map_err(|e| SchemaError::arrow(path, e))
}

/// Read one row group of a parquet file as one batch.
pub fn read_row_group(path: &Path, row_group: usize) -> Result<RecordBatch> {
    let file = File::open(path).map_err(|e| SchemaError::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| SchemaError::parquet(path, e))?;
    let groups = builder.metadata().num_row_groups();
    if row_group >= groups {
        return Err(SchemaError::invalid(
            path,
            "row groups",
            format!("has {groups}, row group {row_group} was asked for"),
        ));
    }
    let rows = builder.metadata().row_group(row_group).num_rows().max(1) as usize;
    let schema = builder.schema().clone();
    let reader = builder
        .with_row_groups(vec![row_group])
        .with_batch_size(rows)
        .build()
        .map_err(|e| SchemaError::parquet(path, e))?;
    let batches: Vec<RecordBatch> =
        reader.collect::<std::result::Result<_, _>>().map_err(|e| SchemaError::arrow(path, e))?;
    arrow::compute::concat_batches(&schema, &batches).map_err(|e| SchemaError::arrow(path, e))
}

/// A column of `batch` downcast to the array type `A`.
pub fn column<'a, A: Array + 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a A> {
    let col = batch.column_by_name(name).ok_or_else(|| SchemaError::invalid(path, name, "column is missing"))?;
    col.as_any().downcast_ref::<A>().ok_or_else(|| {
        SchemaError::invalid(
            path,
            name,
            format!("has type {}, expected {}", col.data_type(), std::any::type_name::<A>()),
        )
    })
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
