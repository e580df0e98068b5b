//! Arrow columns and the Parquet files they go into (snappy, as LeRobot writes its own). Vector
//! features are fixed-size lists of float32, which is what Hugging Face `datasets` makes of a
//! LeRobot feature of shape `[n]`.

use arrow_array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray,
    RecordBatch, StringArray, StructArray,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// Named columns in order, built up one at a time.
#[derive(Default)]
pub(crate) struct Columns {
    fields: Vec<Field>,
    arrays: Vec<ArrayRef>,
}

impl Columns {
    /// Columns are nullable, as Hugging Face `datasets` writes them: it takes a column's type
    /// from the schema metadata only where the field matches that type exactly.
    fn add(&mut self, name: &str, array: ArrayRef) {
        self.fields.push(Field::new(name, array.data_type().clone(), true));
        self.arrays.push(array);
    }

    pub fn i64(&mut self, name: &str, values: Vec<i64>) {
        self.add(name, Arc::new(Int64Array::from(values)));
    }

    pub fn f32(&mut self, name: &str, values: Vec<f32>) {
        self.add(name, Arc::new(Float32Array::from(values)));
    }

    pub fn f64(&mut self, name: &str, values: Vec<f64>) {
        self.add(name, Arc::new(Float64Array::from(values)));
    }

    pub fn bool(&mut self, name: &str, values: Vec<bool>) {
        self.add(name, Arc::new(BooleanArray::from(values)));
    }

    pub fn string(&mut self, name: &str, values: Vec<String>) {
        self.add(name, Arc::new(StringArray::from(values)));
    }

    /// Rows of `dim` float32 values, given row-major in `flat`.
    pub(crate) fn f32_vectors(&mut self, name: &str, dim: usize, flat: Vec<f32>) -> anyhow::Result<()> {
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let size = i32::try_from(dim)?;
        let array = FixedSizeListArray::try_new(item, size, Arc::new(Float32Array::from(flat)), None)?;
        self.add(name, Arc::new(array));
        Ok(())
    }

    /// One list of strings per row.
    pub(crate) fn string_lists(&mut self, name: &str, rows: Vec<Vec<String>>) -> anyhow::Result<()> {
        let item = Arc::new(Field::new("item", DataType::Utf8, true));
        let offsets = OffsetBuffer::from_lengths(rows.iter().map(Vec::len));
        let values = StringArray::from(rows.into_iter().flatten().collect::<Vec<_>>());
        self.add(name, Arc::new(ListArray::try_new(item, offsets, Arc::new(values), None)?));
        Ok(())
    }

    /// Encoded images as Hugging Face's `Image` feature stores them: `{bytes, path}`.
    pub fn images(&mut self, name: &str, encoded: Vec<Vec<u8>>) -> anyhow::Result<()> {
        let paths: Vec<Option<String>> = vec![None; encoded.len()];
        let fields =
            Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)]);
        let bytes = BinaryArray::from_iter_values(encoded.iter());
        let array = StructArray::try_new(fields, vec![Arc::new(bytes), Arc::new(StringArray::from(paths))], None)?;
        self.add(name, Arc::new(array));
        Ok(())
    }

    /// Write as one Parquet file with `metadata` in the Arrow schema.
    pub fn write(self, path: &Path, metadata: HashMap<String, String>) -> anyhow::Result<()> {
        let schema = Arc::new(Schema::new_with_metadata(self.fields, metadata));
        let batch = RecordBatch::try_new(schema.clone(), self.arrays)?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
        }
        let file = std::fs::File::create(path).map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?;
        let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
        let mut writer = ArrowWriter::try_new(file, schema, Some(props))?;
        writer.write(&batch)?;
        writer.close()?;
        Ok(())
    }
}

/// The `pandas` schema metadata that makes `pd.read_parquet` restore `index` as the frame's
/// index (LeRobot looks tasks up by their string index).
pub(crate) fn pandas_index_metadata(index: &str, columns: &[(&str, &str)]) -> HashMap<String, String> {
    let column = |name: &str, pandas_type: &str| {
        let numpy_type = if pandas_type == "unicode" { "object" } else { pandas_type };
        serde_json::json!({"name": name, "field_name": name, "pandas_type": pandas_type, "numpy_type": numpy_type, "metadata": null})
    };
    let mut cols: Vec<serde_json::Value> = columns.iter().map(|(n, t)| column(n, t)).collect();
    cols.push(column(index, "unicode"));
    let meta = serde_json::json!({
        "index_columns": [index],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": cols,
        "creator": {"library": "dexloop", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3",
    });
    HashMap::from([("pandas".to_string(), meta.to_string())])
}
