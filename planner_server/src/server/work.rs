//! How the core's [`Work`] runs: pure computation and file writing, with no transport, so the
//! edge runs it on its pools and the core's tests run it in line.

use std::sync::atomic::Ordering;
use std::time::Instant;

use super::core::job::{capture_to_posed, check_handed_view_space, localize_job, recover_job};
use super::core::{ArchiveJob, Replan, Work, WorkDone};
use super::store::StoredCapture;
use super::workers::{FailureKind, ProxyBuilt, ProxyFailure};
use crate::plan::plan_in_world;
use crate::proxy::{HullProxy, PosedImage, ProxyBackend, ProxyInput};

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Which pool a work item belongs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pool {
    /// Covering and path (the planning pool).
    Planning,
    /// Localization, proxies, decoding (the server's compute pool).
    Compute,
    /// File writing (a blocking thread).
    Files,
}

impl Work {
    /// Where this work runs.
    pub fn pool(&self) -> Pool {
        match self {
            Work::Plan { .. } => Pool::Planning,
            Work::Archive(_) => Pool::Files,
            _ => Pool::Compute,
        }
    }

    /// Does the work.
    pub fn run(self) -> WorkDone {
        let t = Instant::now();
        match self {
            Work::Localize {
                job,
                carving,
                region,
                plan,
            } => WorkDone::Localized {
                job,
                result: localize_job(&carving, &region, &plan),
                ms: ms_since(t),
            },
            Work::Hull {
                job,
                carving,
                references,
                localization,
            } => {
                let references: Result<Vec<PosedImage>, String> =
                    references.iter().map(capture_to_posed).collect();
                let result = references
                    .and_then(|references| {
                        HullProxy::default()
                            .build(&ProxyInput {
                                carving: &carving,
                                reference: &references,
                                localization: &localization,
                            })
                            .map_err(|e| e.to_string())
                    })
                    .map(|mesh| ProxyBuilt { mesh, iou: None })
                    .map_err(|message| ProxyFailure {
                        kind: FailureKind::Failed,
                        message,
                    });
                WorkDone::Proxied {
                    job,
                    worker: None,
                    result,
                    ms: ms_since(t),
                }
            }
            Work::Plan {
                job,
                proxy,
                localization,
                config,
                abandoned,
            } => {
                // A job that ended while its plan waited for a thread is not planned.
                if abandoned.load(Ordering::SeqCst) {
                    return WorkDone::Planned {
                        job,
                        result: None,
                        ms: 0.0,
                    };
                }
                let result = plan_in_world(
                    &proxy,
                    localization.center,
                    localization.size,
                    &nalgebra::Similarity3::identity(),
                    &config,
                )
                .map(|p| {
                    if !p.proven() {
                        tracing::warn!(
                            covering_gap = p.optimality.covering_gap,
                            path_gap = p.optimality.path_gap,
                            beta_certified = p.optimality.beta_certified,
                            "{job}: plan not proven optimal (a solver time limit was hit)"
                        );
                    }
                    (
                        p.path.iter().map(|&v| v as u32).collect(),
                        p.movement_cost,
                        Box::new(p.report()),
                    )
                })
                .map_err(|e| e.to_string());
                WorkDone::Planned {
                    job,
                    result: Some(result),
                    ms: ms_since(t),
                }
            }
            Work::Adopt {
                loaded,
                region,
                plan,
            } => {
                let carving: Vec<(String, Vec<u8>)> = loaded
                    .inputs
                    .iter()
                    .filter(|(name, _)| name == "carving")
                    .cloned()
                    .collect();
                let (mut job, problem) = recover_job(*loaded, Some(region), &plan, t);
                job.awaiting_robot = false;
                let replan = problem
                    .is_none()
                    .then(|| check_handed_view_space(&job))
                    .flatten()
                    .map(|why| Replan {
                        why,
                        inputs: carving,
                    });
                WorkDone::Adopted {
                    job: Box::new(job),
                    problem,
                    replan,
                }
            }
            Work::CheckUpload {
                job,
                sequence,
                capture,
                expected,
            } => WorkDone::UploadChecked {
                job,
                sequence,
                result: check_upload(*capture, expected).map(Box::new),
            },
            Work::Archive(archive) => {
                let job = archive.job.clone();
                WorkDone::Archived {
                    job,
                    result: write_archive(*archive),
                }
            }
        }
    }
}

/// An upload decodes (image, and mask if any) at the robot's declared size.
fn check_upload(stored: StoredCapture, expected: (u32, u32)) -> Result<StoredCapture, String> {
    let c = &stored.capture;
    c.world_from_camera
        .isometry()
        .ok_or("the capture's pose is not a valid pose")?;
    let image = c.image.to_rgb()?;
    if (image.width, image.height) != expected {
        return Err(format!(
            "image is {}×{}, the robot declared {}×{}",
            image.width, image.height, expected.0, expected.1
        ));
    }
    if let Some(mask) = &c.mask {
        mask.to_mask()?;
    }
    Ok(stored)
}

/// Writes the dataset and syncs its files and folder; the archive is complete or an error.
fn write_archive(archive: ArchiveJob) -> Result<std::path::PathBuf, String> {
    let ArchiveJob {
        dir,
        captures,
        info,
        ..
    } = archive;
    let mut frames = Vec::with_capacity(captures.len());
    let mut intrinsics = None;
    for (i, stored) in captures.iter().enumerate() {
        let c = &stored.capture;
        let pose = c
            .world_from_camera
            .isometry()
            .ok_or_else(|| format!("capture {i}: invalid pose"))?;
        let image = c.image.to_rgb().map_err(|e| format!("capture {i}: {e}"))?;
        let mask = match &c.mask {
            Some(m) => Some(m.to_mask().map_err(|e| format!("capture {i} mask: {e}"))?),
            None => None,
        };
        intrinsics.get_or_insert(c.intrinsics);
        frames.push(protocol::dataset::DatasetFrame {
            image,
            mask,
            world_from_camera: pose,
        });
    }
    let intrinsics = intrinsics.ok_or("no captures to archive")?;
    protocol::dataset::write_dataset(&dir, &intrinsics, &frames, info, &|_| Ok(()))
        .map_err(|e| e.to_string())?;
    sync_tree(&dir).map_err(|e| format!("syncing {}: {e}", dir.display()))?;
    Ok(dir)
}

/// fsyncs every file under `dir`, then each folder from `dir` up to its parent, so the
/// dataset survives a power loss once this returns.
fn sync_tree(dir: &std::path::Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let path = entry.path();
        if entry.file_type()?.is_dir() {
            sync_tree(&path)?;
        } else {
            std::fs::File::open(&path)?.sync_all()?;
        }
    }
    std::fs::File::open(dir)?.sync_all()?;
    if let Some(parent) = dir.parent() {
        std::fs::File::open(parent)?.sync_all()?;
    }
    Ok(())
}
