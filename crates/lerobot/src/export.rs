//! The writer: an `EpisodeDataset` → a LeRobotDataset v3.0 directory.

use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use resdock_env::EpisodeDataset;
use serde_json::{json, Value};

use crate::stats::FeatureStats;
use crate::{LeRobotError, Result};

/// The LeRobotDataset format version written (`meta/info.json`'s `codebase_version`).
pub const CODEBASE_VERSION: &str = "v3.0";

/// Frames per data file chunk (LeRobot's default `chunks_size`): every file here is chunk 0.
const CHUNKS_SIZE: usize = 1000;

const DATA_FILE: &str = "data/chunk-000/file-000.parquet";
const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";
const TASKS_FILE: &str = "meta/tasks.parquet";

/// What to call things in the exported dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Control rate of the recorded steps (Hz); `timestamp = frame_index / fps`.
    pub fps: u32,
    /// The one task string every episode carries.
    pub task: String,
    /// `info.json`'s `robot_type`.
    pub robot_type: String,
    /// One name per observation dimension (`observation.state`'s `names`).
    pub state_names: Vec<String>,
    /// One name per action dimension (`action`'s `names`).
    pub action_names: Vec<String>,
}

/// What [`export_lerobot`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// Episodes written.
    pub episodes: usize,
    /// Frames written (the dataset's steps).
    pub frames: usize,
}

/// Writes `ds` under `dir` as a state-only LeRobotDataset v3.0 (see the crate docs for the
/// layout); existing files of the same names are replaced atomically.
///
/// Errors: names whose counts differ from the dataset's dimensions, `fps = 0`, an empty
/// dataset, an empty task ([`LeRobotError::InvalidOptions`]); a failed write.
pub fn export_lerobot(
    ds: &EpisodeDataset,
    dir: &Path,
    opts: &ExportOptions,
) -> Result<ExportSummary> {
    check(ds, opts)?;
    let (n, e) = (ds.num_steps(), ds.num_episodes());
    let (d_o, d_a) = (ds.obs_dim(), ds.action_dim());
    let mut frame_index = Vec::with_capacity(n);
    let mut episode_index = Vec::with_capacity(n);
    let mut from = Vec::with_capacity(e);
    let mut start = 0usize;
    for (k, &end) in ds.episode_ends().iter().enumerate() {
        frame_index.extend((0..end - start).map(|i| i as i64));
        episode_index.extend(std::iter::repeat_n(k as i64, end - start));
        from.push(start as i64);
        start = end;
    }
    let timestamps: Vec<f32> = frame_index
        .iter()
        .map(|&f| f as f32 / opts.fps as f32)
        .collect();
    let index: Vec<i64> = (0..n as i64).collect();

    let data = RecordBatch::try_from_iter(vec![
        ("observation.state", fixed_list(ds.obs(), d_o, DATA_FILE)?),
        ("action", fixed_list(ds.actions(), d_a, DATA_FILE)?),
        (
            "timestamp",
            Arc::new(Float32Array::from(timestamps.clone())) as ArrayRef,
        ),
        (
            "frame_index",
            Arc::new(Int64Array::from(frame_index.clone())) as ArrayRef,
        ),
        (
            "episode_index",
            Arc::new(Int64Array::from(episode_index.clone())) as ArrayRef,
        ),
        (
            "index",
            Arc::new(Int64Array::from(index.clone())) as ArrayRef,
        ),
        (
            "task_index",
            Arc::new(Int64Array::from(vec![0i64; n])) as ArrayRef,
        ),
    ])
    .map_err(parquet_err(DATA_FILE))?;

    let lengths: Vec<i64> = ds
        .episode_ends()
        .iter()
        .zip(&from)
        .map(|(&end, &f)| end as i64 - f)
        .collect();
    let to: Vec<i64> = ds.episode_ends().iter().map(|&x| x as i64).collect();
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for _ in 0..e {
        tasks.values().append_value(&opts.task);
        tasks.append(true);
    }
    let zeros = || Arc::new(Int64Array::from(vec![0i64; e])) as ArrayRef;
    let episodes = RecordBatch::try_from_iter(vec![
        (
            "episode_index",
            Arc::new(Int64Array::from((0..e as i64).collect::<Vec<_>>())) as ArrayRef,
        ),
        ("tasks", Arc::new(tasks.finish()) as ArrayRef),
        ("length", Arc::new(Int64Array::from(lengths)) as ArrayRef),
        ("data/chunk_index", zeros()),
        ("data/file_index", zeros()),
        (
            "dataset_from_index",
            Arc::new(Int64Array::from(from)) as ArrayRef,
        ),
        (
            "dataset_to_index",
            Arc::new(Int64Array::from(to)) as ArrayRef,
        ),
        ("meta/episodes/chunk_index", zeros()),
        ("meta/episodes/file_index", zeros()),
    ])
    .map_err(parquet_err(EPISODES_FILE))?;

    let tasks = tasks_batch(&opts.task)?;

    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let i64s = |v: &[i64]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let stats = json!({
        "observation.state": FeatureStats::of(&f64s(ds.obs()), d_o).to_json(),
        "action": FeatureStats::of(&f64s(ds.actions()), d_a).to_json(),
        "timestamp": FeatureStats::of(&f64s(&timestamps), 1).to_json(),
        "frame_index": FeatureStats::of(&i64s(&frame_index), 1).to_json(),
        "episode_index": FeatureStats::of(&i64s(&episode_index), 1).to_json(),
        "index": FeatureStats::of(&i64s(&index), 1).to_json(),
        "task_index": FeatureStats::of(&vec![0.0; n], 1).to_json(),
    });

    for sub in ["data/chunk-000", "meta/episodes/chunk-000"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|source| LeRobotError::Io { path: p, source })?;
    }
    write_parquet(dir, DATA_FILE, &data)?;
    write_parquet(dir, EPISODES_FILE, &episodes)?;
    write_parquet(dir, TASKS_FILE, &tasks)?;
    write_json(dir, "meta/stats.json", &stats)?;
    // Last: info.json makes the directory a dataset.
    write_json(dir, "meta/info.json", &info_json(ds, opts))?;
    Ok(ExportSummary {
        episodes: e,
        frames: n,
    })
}

fn check(ds: &EpisodeDataset, opts: &ExportOptions) -> Result<()> {
    let invalid = |what, reason: String| Err(LeRobotError::InvalidOptions { what, reason });
    if opts.fps == 0 {
        return invalid("fps", "must be ≥ 1, got 0".into());
    }
    if opts.task.is_empty() {
        return invalid("task", "must not be empty".into());
    }
    if ds.num_episodes() == 0 {
        return invalid("dataset", "has no episodes".into());
    }
    if opts.state_names.len() != ds.obs_dim() {
        return invalid(
            "state_names",
            format!(
                "{} names for {}-D observations",
                opts.state_names.len(),
                ds.obs_dim()
            ),
        );
    }
    if opts.action_names.len() != ds.action_dim() {
        return invalid(
            "action_names",
            format!(
                "{} names for {}-D actions",
                opts.action_names.len(),
                ds.action_dim()
            ),
        );
    }
    Ok(())
}

fn parquet_err<E: std::fmt::Display>(file: &'static str) -> impl Fn(E) -> LeRobotError {
    move |e| LeRobotError::Parquet {
        file: file.into(),
        message: e.to_string(),
    }
}

/// `[n, dim]` row-major values as a `FixedSizeList<float32, dim>` column (child field `item`,
/// as Hugging Face `datasets` writes a `Sequence(length=dim)`).
fn fixed_list(values: &[f32], dim: usize, file: &'static str) -> Result<ArrayRef> {
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let list = FixedSizeListArray::try_new(
        item,
        dim as i32,
        Arc::new(Float32Array::from(values.to_vec())),
        None,
    )
    .map_err(parquet_err(file))?;
    Ok(Arc::new(list))
}

/// `meta/tasks.parquet`: column `task_index`, and `task` marked as the pandas index.
fn tasks_batch(task: &str) -> Result<RecordBatch> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "resdock-lerobot", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema = Schema::new(vec![
        Field::new("task_index", DataType::Int64, false),
        Field::new("task", DataType::Utf8, false),
    ])
    .with_metadata([("pandas".to_string(), pandas.to_string())].into());
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from(vec![0i64])),
            Arc::new(StringArray::from(vec![task])),
        ],
    )
    .map_err(parquet_err(TASKS_FILE))
}

fn write_parquet(dir: &Path, file: &'static str, batch: &RecordBatch) -> Result<()> {
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut buf = Vec::new();
    let mut w =
        ArrowWriter::try_new(&mut buf, batch.schema(), Some(props)).map_err(parquet_err(file))?;
    w.write(batch).map_err(parquet_err(file))?;
    w.close().map_err(parquet_err(file))?;
    resdock_env::write_atomic(&dir.join(file), &buf)?;
    Ok(())
}

fn write_json(dir: &Path, file: &str, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).expect("JSON values serialise");
    resdock_env::write_atomic(&dir.join(file), text.as_bytes())?;
    Ok(())
}

fn info_json(ds: &EpisodeDataset, opts: &ExportOptions) -> Value {
    let scalar = |dtype: &str| json!({"dtype": dtype, "shape": [1], "names": null});
    json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": opts.robot_type,
        "total_episodes": ds.num_episodes(),
        "total_frames": ds.num_steps(),
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": opts.fps,
        "splits": {"train": format!("0:{}", ds.num_episodes())},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [ds.obs_dim()], "names": opts.state_names},
            "action": {"dtype": "float32", "shape": [ds.action_dim()], "names": opts.action_names},
            "timestamp": scalar("float32"),
            "frame_index": scalar("int64"),
            "episode_index": scalar("int64"),
            "index": scalar("int64"),
            "task_index": scalar("int64"),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn tiny() -> EpisodeDataset {
        let obs: Vec<f32> = (0..5 * 2).map(|i| i as f32 * 0.5).collect();
        let act: Vec<f32> = (0..5).map(|i| -(i as f32)).collect();
        EpisodeDataset::new(2, 1, obs, act, vec![2, 5], BTreeMap::new()).unwrap()
    }

    fn opts() -> ExportOptions {
        ExportOptions {
            fps: 10,
            task: "dock".into(),
            robot_type: "kr210".into(),
            state_names: vec!["a".into(), "b".into()],
            action_names: vec!["u".into()],
        }
    }

    /// Law: every file of the layout is written, and info.json's totals are the dataset's.
    #[test]
    fn writes_the_v3_layout() {
        let dir = std::env::temp_dir().join(format!("resdock-lerobot-{}", std::process::id()));
        let s = export_lerobot(&tiny(), &dir, &opts()).unwrap();
        assert_eq!(
            s,
            ExportSummary {
                episodes: 2,
                frames: 5
            }
        );
        for f in [
            DATA_FILE,
            EPISODES_FILE,
            TASKS_FILE,
            "meta/stats.json",
            "meta/info.json",
        ] {
            assert!(dir.join(f).is_file(), "{f}");
        }
        let info: Value =
            serde_json::from_slice(&std::fs::read(dir.join("meta/info.json")).unwrap()).unwrap();
        assert_eq!(info["codebase_version"], "v3.0");
        assert_eq!(
            (
                info["total_frames"].as_u64(),
                info["total_episodes"].as_u64()
            ),
            (Some(5), Some(2))
        );
        assert_eq!(info["features"]["observation.state"]["shape"], json!([2]));
        let parquet = std::fs::read(dir.join(DATA_FILE)).unwrap();
        assert_eq!(&parquet[..4], b"PAR1");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Names that do not match the dimensions are refused before anything is written.
    #[test]
    fn mismatched_names_are_refused() {
        let mut o = opts();
        o.state_names.pop();
        let dir = std::env::temp_dir().join(format!("resdock-lerobot-bad-{}", std::process::id()));
        assert!(matches!(
            export_lerobot(&tiny(), &dir, &o),
            Err(LeRobotError::InvalidOptions {
                what: "state_names",
                ..
            })
        ));
        assert!(!dir.exists());
        let o = ExportOptions { fps: 0, ..opts() };
        assert!(export_lerobot(&tiny(), &dir, &o).is_err());
    }
}
