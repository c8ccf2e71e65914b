//! What a decoded message must satisfy besides its layout ([`Message::validate`]): valid ids,
//! finite poses, images that decode to their declared sizes, consistent reachability and plans.

use super::*;

fn check_poses(poses: &[WirePose]) -> Result<(), String> {
    match poses.iter().position(|p| p.isometry().is_none()) {
        Some(i) => Err(format!("pose {i} is not finite with a unit quaternion")),
        None => Ok(()),
    }
}

fn check_capture(c: &PosedCapture) -> Result<(), String> {
    c.intrinsics.validate()?;
    check_poses(&[c.world_from_camera])?;
    c.image.check_size()?;
    if c.image.width != c.intrinsics.width || c.image.height != c.intrinsics.height {
        return Err("image size differs from the intrinsics".into());
    }
    if let Some(m) = &c.mask {
        m.check_size()?;
        if m.width != c.image.width || m.height != c.image.height {
            return Err("mask size differs from the image".into());
        }
    }
    Ok(())
}

fn check_description(d: &RobotDescription) -> Result<(), String> {
    d.intrinsics.validate()?;
    check_poses(&[d.world_from_base])
}

fn check_reachability(
    reachable: &[bool],
    reference_views: &[u32],
    captures: &[PosedCapture],
) -> Result<(), String> {
    if reference_views.len() != captures.len() {
        return Err("one capture per reference view".into());
    }
    if reference_views
        .iter()
        .any(|&v| v as usize >= reachable.len())
    {
        return Err("reference view index out of range".into());
    }
    captures.iter().try_for_each(check_capture)
}

fn check_plan(path: &[u32], poses: &[WirePose], movement_cost: f64) -> Result<(), String> {
    if path.len() != poses.len() || !movement_cost.is_finite() {
        return Err("plan path and poses differ in length".into());
    }
    check_poses(poses)
}

fn check_id(id: &str) -> Result<(), String> {
    if valid_id(id) {
        Ok(())
    } else {
        Err(format!("invalid id '{id}'"))
    }
}

impl Message {
    /// Checks ids, poses, images and sizes.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Message::Hello {
                robot,
                description,
                resume_job,
                ..
            } => {
                check_id(robot)?;
                if let Some(j) = resume_job {
                    check_id(j)?;
                }
                check_description(description)
            }
            Message::HelloAck {
                job, carving_poses, ..
            } => {
                check_id(job)?;
                check_poses(carving_poses)
            }
            Message::CarvingCapture { job, captures } => {
                check_id(job)?;
                captures.iter().try_for_each(check_capture)
            }
            Message::ViewSpace {
                job,
                center,
                size,
                candidates,
                ..
            } => {
                check_id(job)?;
                if !(center.iter().all(|c| c.is_finite()) && size.is_finite() && *size > 0.0) {
                    return Err("view space centre/size not finite".into());
                }
                check_poses(candidates)
            }
            Message::Reachability {
                job,
                reachable,
                reference_views,
                captures,
            } => {
                check_id(job)?;
                check_reachability(reachable, reference_views, captures)
            }
            Message::Plan {
                job,
                path,
                poses,
                movement_cost,
            }
            | Message::Replanned {
                job,
                path,
                poses,
                movement_cost,
                ..
            } => {
                check_id(job)?;
                check_plan(path, poses, *movement_cost)
            }
            Message::Progress { job, .. }
            | Message::ReplanRequest { job, .. }
            | Message::ExecutionDone { job, .. }
            | Message::Cancel { job, .. } => check_id(job),
            Message::CaptureUpload { job, capture, .. } => {
                check_id(job)?;
                check_capture(capture)
            }
            Message::Error { job, .. } => job.as_deref().map_or(Ok(()), check_id),
            Message::Busy { .. } => Ok(()),
            Message::Handover {
                robot,
                description,
                job,
                carving,
                reachability,
                plan,
            } => {
                check_id(robot)?;
                check_id(job)?;
                check_description(description)?;
                carving.iter().try_for_each(check_capture)?;
                if let Some(r) = reachability {
                    check_reachability(&r.reachable, &r.reference_views, &r.captures)?;
                }
                if let Some(p) = plan {
                    check_plan(&p.path, &p.poses, p.movement_cost)?;
                }
                // Each stage needs the ones before it.
                if (reachability.is_some() && carving.is_empty())
                    || (plan.is_some() && reachability.is_none())
                {
                    return Err("a handover's stages must be complete up to the last".into());
                }
                Ok(())
            }
            Message::JobStatus { job, .. } => check_id(job),
            Message::ProxyRequest {
                job,
                robot,
                center,
                size,
                references,
            } => {
                check_id(job)?;
                check_id(robot)?;
                if !(center.iter().all(|c| c.is_finite()) && size.is_finite() && *size > 0.0) {
                    return Err("proxy request centre/size not finite".into());
                }
                references.iter().try_for_each(check_capture)
            }
            Message::ProxyReply {
                job,
                positions,
                triangles,
                colors,
                iou,
            } => {
                check_id(job)?;
                if colors.len() != positions.len() {
                    return Err("one colour per vertex".into());
                }
                if !crate::mesh::colors_in_unit_range(colors) {
                    return Err("vertex colour outside [0, 1]".into());
                }
                if iou.is_some_and(|v| !(v.is_finite() && (0.0..=1.0).contains(&v))) {
                    return Err("IoU outside [0, 1]".into());
                }
                if triangles
                    .iter()
                    .any(|t| t.iter().any(|&i| i as usize >= positions.len()))
                {
                    return Err("triangle index out of range".into());
                }
                if positions.iter().flatten().any(|v| !v.is_finite()) {
                    return Err("non-finite vertex".into());
                }
                Ok(())
            }
            Message::ProxyProgress { job, progress, .. } => {
                check_id(job)?;
                if !(progress.is_finite() && (0.0..=1.0).contains(progress)) {
                    return Err(format!("progress {progress} outside [0, 1]"));
                }
                Ok(())
            }
            Message::ProxyCancel { job, .. } => check_id(job),
            Message::WorkerInfo { worker, slots, .. } => {
                check_id(worker)?;
                if *slots == 0 || *slots > MAX_WORKER_SLOTS {
                    return Err(format!("{slots} slots (1 to {MAX_WORKER_SLOTS})"));
                }
                Ok(())
            }
        }
    }
}
