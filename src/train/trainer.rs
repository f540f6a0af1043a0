//! The training loop: a dataset, a text encoder and a [`TrainConfig`] in; a run folder out with
//! the resolved `config.toml`, a JSON Lines metrics log and checkpoints written atomically.
//!
//! Run folder layout:
//! ```text
//! RUN/config.toml       the configuration used (after command-line overrides)
//! RUN/metrics.jsonl     one line per logged iteration: every loss term, codes used, perplexity,
//!                       MI (bits), reinitialisation events, epoch, elapsed seconds
//! RUN/ckpt/             the checkpoint (its files: [`crate::checkpoint::layout`])
//! RUN/snapshots/        copies of the weights at chosen iterations (`snapshot_every`)
//! RUN/.lock             the pid of the training writing into RUN (see `rundir`)
//! ```
//! A checkpoint is written into `ckpt.new/` and swapped into place, so a crash never leaves a
//! half-written `ckpt/`; `--resume` recovers every intermediate state of the swap and a fresh run
//! refuses a folder holding any of them (the state machine is in [`super::rundir`]). Weights are
//! checked finite (and to give finite losses) before every checkpoint, so a diverging run
//! never overwrites its last good checkpoint. Every step's randomness is a function of
//! `(seed, iteration)`, so a resumed run continues exactly as an uninterrupted one would (batch
//! order is a function of `(seed, epoch)`).

use super::batch::TrajBatcher;
use super::config::TrainConfig;
use super::rundir;
use crate::checkpoint::meta::short;
use crate::checkpoint::{
    write_dir, CheckpointError, CheckpointMeta, DataId, EncoderId, RUN_FORMAT, RUN_VERSION,
};
use crate::data::{DataError, Dataset};
use crate::model::{Batch, Model, ModelError, ModelRng, StepReport};
use crate::text::{load_encoder, EmbeddingCache, TextError};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(Box<DataError>),
    #[error("text encoder: {0}")]
    Text(Box<TextError>),
    #[error(transparent)]
    Model(Box<ModelError>),
    /// Reading or writing a checkpoint.
    #[error(transparent)]
    Checkpoint(Box<CheckpointError>),
    #[error("{}: {msg}", path.display())]
    Config { path: PathBuf, msg: String },
    #[error("{}: {action}: {err}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        err: std::io::Error,
    },
    #[error("{0}")]
    Mismatch(String),
    /// (Not a `source`: the message already holds candle's, and a chain would print it twice.)
    #[error("candle: {0}")]
    Candle(candle_core::Error),
    /// Training diverged. Nothing from this iteration on was checkpointed; `checkpoint` is
    /// the last checkpoint written before it (folder and iteration), if any.
    #[error(
        "iteration {iteration}: {what} is not finite ({value}); training stopped, {}",
        last_good(checkpoint)
    )]
    NonFinite {
        iteration: u64,
        what: String,
        value: f32,
        checkpoint: Option<(PathBuf, u64)>,
    },
}

impl From<candle_core::Error> for TrainError {
    fn from(e: candle_core::Error) -> Self {
        TrainError::Candle(e)
    }
}

type Result<T> = std::result::Result<T, TrainError>;

fn last_good(c: &Option<(PathBuf, u64)>) -> String {
    match c {
        Some((p, it)) => format!(
            "the last checkpoint written before it is {} (iteration {it})",
            p.display()
        ),
        None => "no checkpoint was written before it".to_string(),
    }
}

impl From<DataError> for TrainError {
    fn from(e: DataError) -> Self {
        TrainError::Data(Box::new(e))
    }
}

impl From<TextError> for TrainError {
    fn from(e: TextError) -> Self {
        TrainError::Text(Box::new(e))
    }
}

impl From<ModelError> for TrainError {
    fn from(e: ModelError) -> Self {
        TrainError::Model(Box::new(e))
    }
}

impl From<CheckpointError> for TrainError {
    fn from(e: CheckpointError) -> Self {
        TrainError::Checkpoint(Box::new(e))
    }
}

fn io<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(std::io::Error) -> TrainError + 'a {
    move |err| TrainError::Io {
        path: path.to_path_buf(),
        action,
        err,
    }
}

/// What to train.
pub struct TrainOptions {
    pub data: PathBuf,
    pub out: PathBuf,
    pub config: TrainConfig,
    /// Continue from `out/ckpt`.
    pub resume: bool,
    /// Start afresh in `out` even if it holds a run: its checkpoints (every state of the swap),
    /// snapshots and metrics log are discarded first, under the run's lock
    /// ([`rundir::discard_checkpoints_locked`]). Not with `resume`.
    pub overwrite: bool,
}

/// Progress of a running training, for progress bars.
#[derive(Clone, Debug)]
pub struct Progress {
    pub iteration: u64,
    pub total_iterations: u64,
    pub epoch: u64,
    pub report: StepReport,
    pub elapsed_s: f64,
}

/// The end of a training run.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub iterations: u64,
    pub epochs_done: u64,
    pub elapsed_s: f64,
    pub checkpoint: PathBuf,
    pub last: Option<StepReport>,
    pub stopped_by: &'static str,
}

fn step_seed(seed: u64, iteration: u64) -> u64 {
    seed ^ iteration
        .wrapping_add(1)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    rundir::write_atomic(path, bytes)
}

/// The first value of `tensors` that is not finite: (name, flat index, value).
fn first_non_finite(
    tensors: &[(String, candle_core::Tensor)],
) -> Result<Option<(String, usize, f32)>> {
    for (name, t) in tensors {
        if !t.dtype().is_float() {
            continue;
        }
        let v = t
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Ok(Some((name.clone(), i, v[i])));
        }
    }
    Ok(None)
}

/// What a checkpoint must pass before it is written: every weight, codebook buffer and
/// optimizer moment finite, and the losses of the weights on `probe` (a fixed batch, with noise
/// of its own so the training's random stream is untouched) finite. Weights that a diverging
/// update blew up to huge but finite values fail the second test. On failure: the
/// [`TrainError::NonFinite`] naming `last`, the last checkpoint written.
fn check_saveable(
    model: &Model,
    opt: &crate::model::FusedAdamW,
    probe: Option<&Batch>,
    seed: u64,
    iteration: u64,
    last: &Option<(PathBuf, u64)>,
) -> Result<()> {
    let fail = |what: String, value: f32| TrainError::NonFinite {
        iteration,
        what,
        value,
        checkpoint: last.clone(),
    };
    if let Some((name, i, v)) = first_non_finite(&model.checkpoint_tensors()?)? {
        return Err(fail(
            format!("weight {name}[{i}] of the checkpoint to be saved"),
            v,
        ));
    }
    let st: Vec<(String, candle_core::Tensor)> = opt.state_tensors()?.into_iter().collect();
    if let Some((name, i, v)) = first_non_finite(&st)? {
        return Err(fail(
            format!("optimizer state {name}[{i}] of the checkpoint to be saved"),
            v,
        ));
    }
    let Some(probe) = probe else {
        return Ok(());
    };
    let mut rng = ModelRng::new(step_seed(seed, iteration) ^ 0x00C4_EC4B_0000_0001);
    let l = model.loss(probe, &mut rng)?;
    let total = l
        .total
        .to_dtype(candle_core::DType::F32)?
        .to_scalar::<f32>()?;
    for (what, v) in [
        ("total", total),
        ("diffusion", l.ddpm),
        ("action", l.action_ce.unwrap_or(0.0)),
        ("reconstruction", l.recon),
        ("commitment", l.commit),
        ("codebook", l.codebook),
    ] {
        if !v.is_finite() {
            return Err(fail(
                format!("the {what} loss of the weights to be checkpointed"),
                v,
            ));
        }
    }
    Ok(())
}

/// Writes the checkpoint into `ckpt.new/` (weights fsynced, `checkpoint.json` last) and swaps it
/// into place (the state machine of [`super::rundir`]).
fn save_checkpoint(
    out: &Path,
    model: &Model,
    opt: &crate::model::FusedAdamW,
    meta: &CheckpointMeta,
) -> Result<PathBuf> {
    rundir::publish_checkpoint(out, |new| {
        let st: Vec<(String, candle_core::Tensor)> = opt.state_tensors()?.into_iter().collect();
        Ok(write_dir(new, model, Some(&st), meta)?)
    })
}

/// `RUN/snapshots/iter-NNNNNNNN/`: the weights and `checkpoint.json` at one iteration (no
/// optimizer state: a snapshot is for evaluation, not for resuming). Written into a temporary
/// folder and renamed, so a snapshot folder is always complete.
fn save_snapshot(out: &Path, model: &Model, meta: &CheckpointMeta) -> Result<PathBuf> {
    let root = out.join("snapshots");
    std::fs::create_dir_all(&root).map_err(io(&root, "creating"))?;
    let dir = root.join(format!("iter-{:08}", meta.iteration));
    let tmp = root.join(format!(".iter-{:08}.tmp", meta.iteration));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp, "removing a stale folder"))?;
    }
    let staged = (|| {
        std::fs::create_dir_all(&tmp).map_err(io(&tmp, "creating"))?;
        Ok::<(), TrainError>(write_dir(&tmp, model, None, meta)?)
    })();
    if let Err(e) = staged {
        // A failed write (disk full) leaves no partial snapshot folder behind.
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(&dir, "replacing"))?;
    }
    std::fs::rename(&tmp, &dir).map_err(io(&dir, "moving the snapshot into place"))?;
    super::rundir::sync_dir(&root)?;
    Ok(dir)
}

/// Trains; `on_progress` is called after every step.
pub fn train(opts: &TrainOptions, on_progress: &mut dyn FnMut(&Progress)) -> Result<TrainSummary> {
    let mut cfg = opts.config.clone();
    cfg.validate().map_err(|msg| TrainError::Config {
        path: PathBuf::from("<config>"),
        msg,
    })?;
    let ds = Dataset::open(&opts.data)?;
    if ds.is_empty() {
        return Err(TrainError::Mismatch(format!(
            "{}: the dataset has no episodes",
            opts.data.display()
        )));
    }
    // Corrupt observations are refused before anything is written, as `stats` and the explorer
    // refuse them (not when a batch first holds one, nor never when training stops before).
    crate::model::obs::check_dataset_observations(&ds).map_err(TrainError::Mismatch)?;
    if !opts.resume {
        // The memory of the data's largest batch, before anything is written.
        let lengths: Vec<usize> = ds.iter().map(|e| e.len()).collect();
        let rows =
            TrajBatcher::with_limit(lengths, cfg.batch_limit(), cfg.seed).max_batch_transitions();
        cfg.check_memory(rows as u64)
            .map_err(|msg| TrainError::Config {
                path: PathBuf::from("<config>"),
                msg,
            })?;
    }
    // Text embeddings of every distinct instruction, once.
    let enc = load_encoder(&cfg.text_encoder)?;
    let encoder_id = EncoderId {
        spec: cfg.text_encoder.clone(),
        name: enc.name().to_string(),
        dim: enc.dim(),
        fingerprint: enc.fingerprint(),
    };
    cfg.model.text_dim = enc.dim();
    let cache = EmbeddingCache::persistent(
        std::sync::Arc::from(enc),
        crate::text::default_cache_dir().as_deref(),
    );
    let instrs: Vec<&str> = ds.iter().map(|e| e.instruction).collect();
    let text_idx = cache.intern(&instrs)?;
    let texts: Vec<std::sync::Arc<[f32]>> = text_idx
        .iter()
        .map(|&i| cache.embedding(i).expect("interned"))
        .collect();
    cache.flush();
    let features = cfg.model.obs.build();
    // Every dataset of format version 1 holds MiniGrid image observations; a continuous-state
    // feature map cannot read them. Refuse before anything is written.
    if let crate::model::ObsSpec::State { dim } = cfg.model.obs {
        return Err(TrainError::Mismatch(format!(
            "{}: the dataset holds MiniGrid observations (7x7x3 image + direction) but the model's observation spec is a continuous state of {dim} values; use `obs = {{ kind = \"minigrid151\" }}` or `{{ kind = \"minigrid-onehot\" }}` in [model]",
            opts.data.display()
        )));
    }
    let data_id = DataId {
        dir: opts.data.display().to_string(),
        level: ds.level(),
        sha256: ds.data_sha256().to_string(),
        episodes: ds.len_episodes(),
        steps: ds.len_steps(),
        seeds: ds.manifest().seeds.clone(),
    };

    if opts.resume && opts.overwrite {
        return Err(TrainError::Mismatch(
            "--resume continues the run in --out and --overwrite discards it: give one of them"
                .into(),
        ));
    }
    if opts.resume && !opts.out.is_dir() {
        return Err(TrainError::Mismatch(format!(
            "--resume: {} does not exist, so there is no run to resume",
            opts.out.display()
        )));
    }
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out, "creating the run folder"))?;
    // One training per run folder; released when `train` returns.
    let lock = rundir::RunLock::acquire(&opts.out)?;
    // Temporary files of a killed training (config.toml, metrics.jsonl being rewritten).
    crate::tmpfile::sweep_stale(&opts.out);
    let mut model;
    let mut opt;
    let (mut iteration, mut epoch, mut batch_in_epoch) = (0u64, 0u64, 0usize);
    // The last checkpoint written: what a divergence falls back on.
    let mut last_ckpt: Option<(PathBuf, u64)> = None;
    if opts.resume {
        if rundir::recover(&opts.out)?.is_none() {
            return Err(TrainError::Mismatch(format!(
                "--resume: {} holds no checkpoint (no {}/checkpoint.json), so there is nothing to resume",
                opts.out.display(),
                crate::checkpoint::layout::CKPT
            )));
        }
        let (dir, meta) = CheckpointMeta::load(&opts.out)?;
        last_ckpt = Some((dir.clone(), meta.iteration));
        if meta.data.sha256 != data_id.sha256 {
            return Err(TrainError::Mismatch(format!(
                "--resume: {} was trained on data {} (sha256 {}), not {} (sha256 {})",
                dir.display(),
                meta.data.dir,
                short(&meta.data.sha256),
                data_id.dir,
                short(&data_id.sha256)
            )));
        }
        if meta.text_encoder.fingerprint != encoder_id.fingerprint {
            return Err(TrainError::Mismatch(format!(
                "--resume: {} was trained with text encoder {}, not {}",
                dir.display(),
                meta.text_encoder.name,
                encoder_id.name
            )));
        }
        // The run's own configuration wins, apart from the stopping criteria given now.
        let stop = (cfg.epochs, cfg.max_iterations, cfg.max_minutes);
        cfg = meta.config.clone();
        (cfg.epochs, cfg.max_iterations, cfg.max_minutes) = stop;
        // The stored configuration passes the checks of a fresh one before it is used (or
        // written back to config.toml): checkpoint.json may have been edited.
        cfg.validate().map_err(|msg| TrainError::Config {
            path: dir.join("checkpoint.json"),
            msg: format!("the configuration stored in `config` is invalid: {msg}"),
        })?;
        meta.verify_weight_file(&dir, "model.safetensors")?;
        meta.verify_weight_file(&dir, "optimizer.safetensors")?;
        model = Model::load(dir.join("model.safetensors"))?;
        opt = model.optimizer()?;
        let st = candle_core::safetensors::load(
            dir.join("optimizer.safetensors"),
            &candle_core::Device::Cpu,
        )
        .map_err(|e| TrainError::Config {
            path: dir.join("optimizer.safetensors"),
            msg: format!("cannot read the optimizer state: {e}"),
        })?;
        opt.load_state_tensors(&st)?;
        iteration = meta.iteration;
        epoch = meta.epoch;
        batch_in_epoch = meta.batch_in_epoch;
    } else {
        if opts.overwrite {
            rundir::discard_checkpoints_locked(&opts.out, &lock)?;
        }
        rundir::check_fresh(&opts.out)?;
        model = Model::init(&cfg.model, cfg.seed)?;
        opt = model.optimizer()?;
    }
    write_atomic(&opts.out.join("config.toml"), cfg.to_toml().as_bytes())?;
    let metrics_path = opts.out.join("metrics.jsonl");
    // A resumed run's log is cut back to its checkpoint; a fresh run starts a new one.
    let mut metrics = if opts.resume {
        rundir::MetricsLog::resume(&metrics_path, iteration)?
    } else {
        rundir::MetricsLog::fresh(&metrics_path)?
    };

    let lengths: Vec<usize> = ds.iter().map(|e| e.len()).collect();
    let batcher = TrajBatcher::with_limit(lengths, cfg.batch_limit(), cfg.seed);
    // (checked again here: a resumed run trains with its checkpoint's batch settings)
    cfg.check_memory(batcher.max_batch_transitions() as u64)
        .map_err(|msg| TrainError::Config {
            path: PathBuf::from("<config>"),
            msg,
        })?;
    let per_epoch = batcher.epoch(0).len() as u64;
    let total = cfg
        .max_iterations
        .unwrap_or(u64::MAX)
        .min(per_epoch.saturating_mul(cfg.epochs));
    // The reinitialisation schedule may be a fraction of the planned run (a time limit alone
    // leaves the plan at the epochs' length).
    model.set_planned_iterations((total < u64::MAX).then_some(total));
    // A fixed batch on which the weights of every checkpoint must give finite losses.
    let probe = match batcher.epoch(0).first() {
        Some(b) => {
            let parts: Vec<_> = b
                .trajs
                .iter()
                .map(|t| (ds.episode(t.episode), 0..t.steps, &texts[t.episode][..]))
                .collect();
            Some(Batch::from_episode_ranges(
                &parts,
                features.as_ref(),
                &cfg.model.action,
            )?)
        }
        None => None,
    };
    let t0 = Instant::now();
    let mut last: Option<StepReport> = None;
    let meta_for =
        |iteration, epoch, batch_in_epoch, last: &Option<StepReport>, cfg: &TrainConfig| {
            CheckpointMeta {
                format: RUN_FORMAT.to_string(),
                version: RUN_VERSION,
                method: cfg.model.method.name().to_string(),
                text_encoder: encoder_id.clone(),
                data: data_id.clone(),
                config: cfg.clone(),
                iteration,
                epoch,
                batch_in_epoch,
                lcsd_version: env!("CARGO_PKG_VERSION").to_string(),
                last: last.as_ref().and_then(|r| serde_json::to_value(r).ok()),
                weights: None,
            }
        };
    let mut stopped_by = "epochs";
    'outer: while epoch < cfg.epochs {
        let batches = batcher.epoch(epoch);
        while batch_in_epoch < batches.len() {
            if iteration >= total {
                stopped_by = "max_iterations";
                break 'outer;
            }
            if cfg
                .max_minutes
                .is_some_and(|m| t0.elapsed().as_secs_f64() >= m * 60.0)
            {
                stopped_by = "max_minutes";
                break 'outer;
            }
            let b = &batches[batch_in_epoch];
            let parts: Vec<_> = b
                .trajs
                .iter()
                .map(|t| (ds.episode(t.episode), 0..t.steps, &texts[t.episode][..]))
                .collect();
            let batch = Batch::from_episode_ranges(&parts, features.as_ref(), &cfg.model.action)?;
            let mut rng = ModelRng::new(step_seed(cfg.seed, iteration));
            // The model counts optimizer steps from 1 (the reinitialisation schedule's numbering).
            let report = model.train_step(&batch, &mut opt, &mut rng, iteration + 1, epoch)?;
            for (what, v) in [
                ("total", report.total),
                ("diffusion", report.ddpm),
                ("action", report.action_ce.unwrap_or(0.0)),
                ("reconstruction", report.recon),
                ("commitment", report.commit),
                ("codebook", report.codebook),
            ] {
                if !v.is_finite() {
                    return Err(TrainError::NonFinite {
                        iteration,
                        what: format!("the {what} loss"),
                        value: v,
                        checkpoint: last_ckpt,
                    });
                }
            }
            iteration += 1;
            batch_in_epoch += 1;
            if iteration % cfg.log_every == 0 || iteration == 1 || !report.reinit.is_empty() {
                let mut line = serde_json::json!({
                    "iteration": iteration,
                    "epoch": epoch,
                    "transitions": batch.len(),
                    "elapsed_s": t0.elapsed().as_secs_f64(),
                    "loss": report.total,
                    "ddpm": report.ddpm,
                    "recon": report.recon,
                    "commit": report.commit,
                    "codebook": report.codebook,
                    "codes_used": report.codes_used,
                    "perplexity": report.perplexity,
                    "mi_bits": report.mi_bits,
                    "mi_relative_bits": report.mi_relative_bits,
                    "mean_run_length": report.mean_run_length,
                    "reinit": report.reinit,
                });
                // The Decision Transformer's behaviour loss (its `ddpm` is 0).
                if let Some(ce) = report.action_ce {
                    line["action_ce"] = ce.into();
                }
                metrics.write_line(&line)?;
            }
            let p = Progress {
                iteration,
                total_iterations: total,
                epoch,
                report: report.clone(),
                elapsed_s: t0.elapsed().as_secs_f64(),
            };
            last = Some(report);
            on_progress(&p);
            let snapshot_due = cfg.snapshot_every.is_some_and(|n| iteration % n == 0);
            let checkpoint_due = iteration % cfg.checkpoint_every == 0;
            if snapshot_due || checkpoint_due {
                check_saveable(
                    &model,
                    &opt,
                    probe.as_ref(),
                    cfg.seed,
                    iteration,
                    &last_ckpt,
                )?;
                // Where the next step starts: (epoch, batch within it).
                let (e, bi) = if batch_in_epoch >= batches.len() {
                    (epoch + 1, 0)
                } else {
                    (epoch, batch_in_epoch)
                };
                let meta = meta_for(iteration, e, bi, &last, &cfg);
                if snapshot_due {
                    save_snapshot(&opts.out, &model, &meta)?;
                }
                if checkpoint_due {
                    let written = save_checkpoint(&opts.out, &model, &opt, &meta)?;
                    last_ckpt = Some((written, iteration));
                }
            }
        }
        epoch += 1;
        batch_in_epoch = 0;
    }
    metrics.sync()?;
    check_saveable(
        &model,
        &opt,
        probe.as_ref(),
        cfg.seed,
        iteration,
        &last_ckpt,
    )?;
    let ckpt = save_checkpoint(
        &opts.out,
        &model,
        &opt,
        &meta_for(iteration, epoch, batch_in_epoch, &last, &cfg),
    )?;
    Ok(TrainSummary {
        iterations: iteration,
        epochs_done: epoch,
        elapsed_s: t0.elapsed().as_secs_f64(),
        checkpoint: ckpt,
        last,
        stopped_by,
    })
}
