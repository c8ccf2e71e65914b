//! The offline pipeline: from a coloured mesh to a plan (`plan.json`).

use std::time::Instant;

use nalgebra::{Point3, Similarity3, Translation3, UnitQuaternion};
use protocol::geometry::to_row_major;
use protocol::mesh::ColorSource;
pub use protocol::monitoring::{PlanReport, Timings};
use protocol::{Intrinsics, Matrix4RowMajor, Mesh};
use serde::{Deserialize, Serialize};

use crate::complexity::{complexity, ComplexityParams};
use crate::covering::{BetaProbe, CoverageRule, CoveringParams};
use crate::path::{local_path_length, shortest_open_path, PathError};
use crate::planners::{select, PlannerKind, SelectionError, SelectionInput};
use crate::surface_set::{SurfaceError, SurfaceParams, SurfaceSet};
use crate::view_space::{
    default_start_direction, hemisphere_directions, min_separation, ViewSpace, ViewSpaceError,
};
use crate::visibility::{compute as compute_visibility, VisibilityParams};

/// Everything the planner needs besides the mesh.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanConfig {
    /// α of the multi-view constraints.
    pub alpha: f64,
    /// Planner variant.
    pub planner: PlannerKind,
    /// Number of candidate views.
    pub views: usize,
    /// View sphere radius as a multiple of the object size.
    pub radius_factor: f64,
    /// Voxels per axis of the surface grid.
    pub grid: usize,
    /// Surface samples drawn from the mesh.
    pub samples: usize,
    /// Points seen by at most this many candidates are not constrained.
    pub min_views: usize,
    /// Start view index (default: nearest to (0, −0.866, 0.5)).
    pub start_view: Option<usize>,
    /// Further views fixed into the selection (already captured).
    pub fixed_views: Vec<usize>,
    /// N for `uniform` and `random`.
    pub num_views: Option<usize>,
    /// Seed for sampling and `random`.
    pub seed: u64,
    /// Time limit of each solver call, seconds.
    pub time_limit: f64,
    /// Wall-clock budget of the whole plan, seconds (`None`: only the per-call limits). Solver
    /// calls get no more than what is left (a call cut short is reported as a gap); a plan
    /// still short of its covering or path when the budget is spent fails with
    /// [`PlanError::Deadline`], so a pathological proxy cannot hold a planning thread.
    pub deadline_s: Option<f64>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Back-face test angle in degrees (`None`: off).
    pub max_incidence_deg: Option<f64>,
    /// Safety sphere radius as a multiple of the object size (local paths wrap it).
    pub safety_margin: f64,
    /// PFHRGB radius in voxels.
    pub complexity_radius_voxels: f64,
    /// Candidates that may be selected (reachability); `None`: all.
    pub allowed: Option<Vec<bool>>,
    /// How points without a covering row are seen by the covering planners (`off`: the
    /// paper's model, they may stay unseen).
    pub coverage: CoverageRule,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            alpha: 6.0,
            planner: PlannerKind::SetRawUniCom,
            views: 144,
            radius_factor: 3.0,
            grid: 50,
            samples: 500_000,
            min_views: 20,
            start_view: None,
            fixed_views: Vec::new(),
            num_views: None,
            seed: 0,
            time_limit: 60.0,
            deadline_s: Some(300.0),
            intrinsics: Intrinsics::default(),
            max_incidence_deg: Some(90.0),
            safety_margin: 1.2,
            complexity_radius_voxels: 2.5,
            allowed: None,
            coverage: CoverageRule::default(),
        }
    }
}

/// One candidate in `plan.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlanCandidate {
    /// Camera centre.
    pub position: [f64; 3],
    /// Camera pose, OpenCV axes, row-major.
    pub world_from_camera: Matrix4RowMajor,
}

/// Optimality certificates.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Optimality {
    /// Relative gap of the covering solution (0 = proven minimal).
    pub covering_gap: f64,
    /// Relative gap of the path (0 = proven shortest).
    pub path_gap: f64,
    /// Whether β is certified as the largest feasible grid value.
    pub beta_certified: bool,
    /// How the path was solved.
    pub path_method: String,
}

/// Covering statistics.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct CoveringStats {
    /// Milliseconds until the final selection was known.
    pub time_to_incumbent_ms: f64,
    /// Milliseconds until the proof.
    pub time_to_proof_ms: f64,
    /// HiGHS solves.
    pub solver_calls: usize,
    /// Rows after merging identical / dominated rows.
    pub reduced_rows: usize,
    /// β probes.
    pub probes: Vec<ProbeRecord>,
}

/// One β probe as written to JSON.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ProbeRecord {
    /// β.
    pub beta: f64,
    /// Feasible?
    pub feasible: bool,
    /// How decided.
    pub method: String,
    /// Milliseconds.
    pub ms: f64,
}

impl From<&BetaProbe> for ProbeRecord {
    fn from(p: &BetaProbe) -> Self {
        Self {
            beta: p.beta,
            feasible: p.feasible,
            method: p.method.name().into(),
            ms: p.ms,
        }
    }
}

/// A plan, as written to `plan.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Plan {
    /// Transform applied to the input mesh (row-major 4×4, a similarity).
    pub world_from_mesh: Matrix4RowMajor,
    /// Object centre in the world.
    pub object_center: [f64; 3],
    /// Object size (bounding-sphere radius about the centre).
    pub object_size: f64,
    /// Candidate views.
    pub candidates: Vec<PlanCandidate>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Selected candidate indices, ascending.
    pub selected: Vec<usize>,
    /// Candidate indices in visiting order, first = start view (where the arm stands); the
    /// other fixed views (already captured) are selected but not visited again.
    pub path: Vec<usize>,
    /// Length of the path.
    pub movement_cost: f64,
    /// α.
    pub alpha: f64,
    /// β.
    pub beta: f64,
    /// Planner name.
    pub planner: String,
    /// Number of surface points.
    pub surface_points: usize,
    /// Number of constrained points.
    pub constrained_points: usize,
    /// Number of points with a coverage-only row (seen by a candidate, not constrained).
    #[serde(default)]
    pub coverage_points: usize,
    /// Selected views that are there only for coverage-only rows (ascending).
    #[serde(default)]
    pub coverage_views: Vec<usize>,
    /// Stage times.
    pub timings_ms: Timings,
    /// Certificates.
    pub optimality: Optimality,
    /// Start view.
    pub start_view: usize,
    /// Fixed views.
    pub fixed_views: Vec<usize>,
    /// View sphere radius.
    pub view_radius: f64,
    /// Smallest angular separation between candidates, degrees.
    pub view_min_separation_deg: f64,
    /// Safety sphere radius used by local paths (around the whole object).
    pub safety_radius: f64,
    /// Half the side of the surface grid's cube (centred on `object_center`; at least
    /// `object_size`, grown so that it contains the whole mesh).
    #[serde(default)]
    pub surface_half_extent: f64,
    /// Mesh samples outside the surface grid (dropped; 0 unless the mesh is degenerate).
    #[serde(default)]
    pub surface_clipped_samples: usize,
    /// Where the surface colours came from.
    pub color_source: ColorSource,
    /// Covering statistics (ILP planners).
    pub covering: Option<CoveringStats>,
    /// The configuration used (without the reachability mask).
    pub config: PlanConfig,
}

impl Plan {
    /// The plan's quality and cost figures.
    pub fn report(&self) -> PlanReport {
        PlanReport {
            beta: self.beta,
            beta_certified: self.optimality.beta_certified,
            covering_gap: self.optimality.covering_gap,
            path_gap: self.optimality.path_gap,
            surface_points: self.surface_points,
            constrained_points: self.constrained_points,
            coverage_points: self.coverage_points,
            coverage_views: self.coverage_views.len(),
            surface_clipped_samples: self.surface_clipped_samples,
            timings_ms: self.timings_ms.clone(),
        }
    }

    /// Whether both stages are proven optimal and β certified.
    pub fn proven(&self) -> bool {
        self.optimality.covering_gap == 0.0
            && self.optimality.path_gap == 0.0
            && self.optimality.beta_certified
    }
}

/// Why planning failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Bad configuration.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The plan's budget ([`PlanConfig::deadline_s`]) was spent before this stage.
    #[error("planning deadline of {deadline_s} s passed before the {stage} stage")]
    Deadline {
        /// The stage that could not start.
        stage: &'static str,
        /// The budget, seconds.
        deadline_s: f64,
    },
    /// The mesh is unusable.
    #[error(transparent)]
    Mesh(#[from] protocol::mesh::MeshError),
    /// View space.
    #[error(transparent)]
    ViewSpace(#[from] ViewSpaceError),
    /// Surface set.
    #[error(transparent)]
    Surface(#[from] SurfaceError),
    /// View selection.
    #[error(transparent)]
    Selection(#[from] SelectionError),
    /// Path.
    #[error(transparent)]
    Path(#[from] PathError),
}

/// The paper's normalisation: vertex centroid to the origin, largest vertex distance 1, after
/// turning the model's up axis to +z.
pub fn normalization(
    mesh: &Mesh,
    z_up_from_model: UnitQuaternion<f64>,
) -> Result<Similarity3<f64>, PlanError> {
    mesh.validate()?;
    let centroid = z_up_from_model * mesh.vertex_centroid().coords;
    let max = mesh
        .positions
        .iter()
        .map(|p| (z_up_from_model * p.coords - centroid).norm())
        .fold(0.0, f64::max);
    if !(max > 0.0 && max.is_finite()) {
        return Err(PlanError::Config("the mesh has no extent".into()));
    }
    let s = 1.0 / max;
    Ok(Similarity3::from_parts(
        Translation3::from(-centroid * s),
        z_up_from_model,
        s,
    ))
}

/// Centre (vertex centroid) and size (largest vertex distance from it) of a mesh.
pub fn center_and_size(mesh: &Mesh) -> (Point3<f64>, f64) {
    let c = mesh.vertex_centroid();
    let size = mesh
        .positions
        .iter()
        .map(|p| (p - c).norm())
        .fold(0.0, f64::max);
    (c, size)
}

fn validate(cfg: &PlanConfig) -> Result<(), PlanError> {
    let bad = |m: String| Err(PlanError::Config(m));
    if !(cfg.alpha.is_finite() && cfg.alpha > 0.0 && cfg.alpha <= 1000.0) {
        return bad(format!("alpha must be in (0, 1000], got {}", cfg.alpha));
    }
    if !(cfg.radius_factor.is_finite() && cfg.radius_factor > 1.0) {
        return bad(format!(
            "radius factor must be > 1 so cameras are outside the object, got {}",
            cfg.radius_factor
        ));
    }
    if !(cfg.safety_margin.is_finite()
        && cfg.safety_margin >= 0.0
        && cfg.safety_margin < cfg.radius_factor)
    {
        return bad(format!(
            "safety margin must be in [0, radius factor), got {}",
            cfg.safety_margin
        ));
    }
    if cfg.samples == 0 || cfg.samples > 50_000_000 {
        return bad(format!(
            "samples must be in 1..=50000000, got {}",
            cfg.samples
        ));
    }
    if !(cfg.time_limit.is_finite() && cfg.time_limit > 0.0) {
        return bad(format!(
            "time limit must be positive, got {}",
            cfg.time_limit
        ));
    }
    if let Some(d) = cfg.deadline_s {
        if !(d.is_finite() && d > 0.0) {
            return bad(format!("deadline must be positive, got {d}"));
        }
    }
    if !(cfg.complexity_radius_voxels.is_finite()
        && cfg.complexity_radius_voxels >= 1.0
        && cfg.complexity_radius_voxels <= 4.0)
    {
        return bad(format!(
            "complexity radius must be in [1, 4] voxels, got {}",
            cfg.complexity_radius_voxels
        ));
    }
    if let Some(a) = cfg.max_incidence_deg {
        if !(a.is_finite() && a > 0.0 && a <= 180.0) {
            return bad(format!(
                "max incidence must be in (0, 180] degrees, got {a}"
            ));
        }
    }
    cfg.intrinsics.validate().map_err(PlanError::Config)?;
    for &v in cfg.fixed_views.iter().chain(cfg.start_view.iter()) {
        if v >= cfg.views {
            return bad(format!(
                "view {v} does not exist ({} candidates)",
                cfg.views
            ));
        }
    }
    if let Some(allowed) = &cfg.allowed {
        if allowed.len() != cfg.views {
            return bad(format!(
                "reachability mask has {} entries for {} views",
                allowed.len(),
                cfg.views
            ));
        }
    }
    if cfg.planner.needs_view_count() && cfg.num_views.is_none() {
        return bad(format!("planner {} needs --num-views", cfg.planner));
    }
    Ok(())
}

/// Plans for a mesh already in the world frame, with the object centre and size given (from
/// localization, or from the mesh itself via [`center_and_size`]).
pub fn plan_in_world(
    mesh_world: &Mesh,
    center: Point3<f64>,
    size: f64,
    world_from_mesh: &Similarity3<f64>,
    cfg: &PlanConfig,
) -> Result<Plan, PlanError> {
    validate(cfg)?;
    mesh_world.validate()?;
    if !(size.is_finite() && size > 0.0 && center.coords.iter().all(|c| c.is_finite())) {
        return Err(PlanError::Config(format!(
            "object size must be positive and the centre finite, got size {size}"
        )));
    }
    let t_total = Instant::now();
    let deadline = cfg
        .deadline_s
        .map(|d| t_total + std::time::Duration::from_secs_f64(d));
    let before = |stage: &'static str| -> Result<(), PlanError> {
        match (deadline, cfg.deadline_s) {
            (Some(at), Some(deadline_s)) if Instant::now() >= at => {
                Err(PlanError::Deadline { stage, deadline_s })
            }
            _ => Ok(()),
        }
    };
    let mut timings = Timings::default();
    let lap = |t: &mut Instant| {
        let ms = t.elapsed().as_secs_f64() * 1e3;
        *t = Instant::now();
        ms
    };
    let mut t = Instant::now();
    let view_space = ViewSpace::hemisphere(center, cfg.radius_factor * size, cfg.views)?;
    let separation = min_separation(&hemisphere_directions(cfg.views)?).to_degrees();
    timings.view_space = lap(&mut t);

    // The surface grid is centred on the view space's centre and contains the whole mesh: the
    // fleet's centre (the carved mesh's centroid) is not the centre of its bounding sphere, and
    // the proxy is built around the latter, so `center ± size` may cut parts of it off.
    let (half_extent, object_radius) =
        mesh_world
            .positions
            .iter()
            .fold((size, size), |(half, radius), p| {
                let d = p - center;
                (half.max(d.abs().max()), radius.max(d.norm()))
            });
    // The safety sphere holds the whole object, not only the sphere of radius `size`.
    let safety_radius = object_radius * cfg.safety_margin;
    if safety_radius >= view_space.radius {
        return Err(PlanError::Config(format!(
            "the object reaches {object_radius:.3} from the centre: its safety sphere \
             ({safety_radius:.3}) would contain the views (radius {:.3})",
            view_space.radius
        )));
    }
    let surface = SurfaceSet::from_mesh(
        mesh_world,
        center,
        half_extent,
        &SurfaceParams {
            grid: cfg.grid,
            samples: cfg.samples,
            seed: cfg.seed,
        },
    )?;
    if surface.clipped_samples > 0 {
        tracing::warn!(
            clipped = surface.clipped_samples,
            half_extent,
            "surface samples outside the grid were dropped"
        );
    }
    timings.surface = lap(&mut t);

    before("visibility")?;
    let vis_params = VisibilityParams {
        intrinsics: cfg.intrinsics,
        max_incidence: cfg.max_incidence_deg.map(f64::to_radians),
    };
    let visibility = compute_visibility(&surface, &view_space, &vis_params);
    timings.visibility = lap(&mut t);

    let complexity = cfg.planner.uses_complexity().then(|| {
        complexity(
            &surface,
            &center,
            &ComplexityParams {
                radius_voxels: cfg.complexity_radius_voxels,
            },
        )
    });
    timings.complexity = lap(&mut t);

    let allowed = cfg
        .allowed
        .clone()
        .unwrap_or_else(|| vec![true; view_space.len()]);
    let start_view = match cfg.start_view {
        Some(s) => s,
        None => view_space
            .nearest_to_direction(&default_start_direction(), &allowed)
            .ok_or_else(|| PlanError::Config("no candidate view is allowed".into()))?,
    };
    let mut fixed = vec![start_view];
    for &f in &cfg.fixed_views {
        if !fixed.contains(&f) {
            fixed.push(f);
        }
    }
    before("covering")?;
    let covering_params = CoveringParams {
        min_views: cfg.min_views,
        time_limit: cfg.time_limit,
        seed: cfg.seed,
        coverage: cfg.coverage,
        deadline,
        ..Default::default()
    };
    let selection = select(
        cfg.planner,
        &SelectionInput {
            view_space: &view_space,
            visibility: &visibility,
            complexity: complexity.as_ref().map(|c| c.normalized.as_slice()),
            allowed: &allowed,
            fixed: &fixed,
            alpha: cfg.alpha,
            covering: covering_params,
            view_count: cfg.num_views,
            seed: cfg.seed,
        },
    )?;
    timings.covering = lap(&mut t);

    // Path from the start view over the selected views not captured yet: fixed views count
    // towards the covering but are not visited again.
    let mut nodes = vec![start_view];
    nodes.extend(
        selection
            .selected
            .iter()
            .copied()
            .filter(|v| !fixed.contains(v)),
    );
    let k = nodes.len();
    let mut cost = vec![0.0; k * k];
    for i in 0..k {
        for j in 0..k {
            cost[i * k + j] = local_path_length(
                &view_space.views[nodes[i]].position,
                &view_space.views[nodes[j]].position,
                &center,
                safety_radius,
            );
        }
    }
    before("path")?;
    let path_limit = match deadline {
        Some(at) => cfg
            .time_limit
            .min(at.saturating_duration_since(Instant::now()).as_secs_f64())
            .max(0.01),
        None => cfg.time_limit,
    };
    let path = shortest_open_path(&cost, k, 0, path_limit)?;
    timings.path = lap(&mut t);
    timings.total = t_total.elapsed().as_secs_f64() * 1e3;

    let covering = selection.covering.as_ref();
    let mut config = cfg.clone();
    config.allowed = None;
    Ok(Plan {
        world_from_mesh: to_row_major(&world_from_mesh.to_homogeneous()),
        object_center: center.coords.into(),
        object_size: size,
        candidates: view_space
            .views
            .iter()
            .map(|v| PlanCandidate {
                position: v.position.coords.into(),
                world_from_camera: to_row_major(&v.world_from_camera.to_homogeneous()),
            })
            .collect(),
        intrinsics: cfg.intrinsics,
        selected: selection.selected.clone(),
        path: path.order.iter().map(|&i| nodes[i]).collect(),
        movement_cost: path.cost,
        alpha: cfg.alpha,
        beta: selection.beta,
        planner: cfg.planner.name().into(),
        surface_points: surface.len(),
        constrained_points: selection.constrained_points,
        coverage_points: selection.coverage_points,
        coverage_views: selection.coverage_views.clone(),
        timings_ms: timings,
        optimality: Optimality {
            covering_gap: covering.map_or(0.0, |c| c.gap),
            path_gap: path.gap,
            beta_certified: covering.is_none_or(|c| c.beta_certified),
            path_method: path.method.into(),
        },
        start_view,
        fixed_views: fixed,
        view_radius: view_space.radius,
        view_min_separation_deg: separation,
        safety_radius,
        surface_half_extent: half_extent,
        surface_clipped_samples: surface.clipped_samples,
        color_source: mesh_world.color_source(),
        covering: covering.map(|c| CoveringStats {
            time_to_incumbent_ms: c.time_to_incumbent_ms,
            time_to_proof_ms: c.time_to_proof_ms,
            solver_calls: c.solver_calls,
            reduced_rows: c.reduced_rows,
            probes: c.probes.iter().map(ProbeRecord::from).collect(),
        }),
        config,
    })
}

/// Normalises a mesh (as in the paper's simulation) and plans for it.
pub fn plan_mesh(
    mesh: &Mesh,
    z_up_from_model: UnitQuaternion<f64>,
    normalize: bool,
    cfg: &PlanConfig,
) -> Result<Plan, PlanError> {
    let world_from_mesh = if normalize {
        normalization(mesh, z_up_from_model)?
    } else {
        Similarity3::from_parts(Translation3::identity(), z_up_from_model, 1.0)
    };
    let mesh_world = mesh.transformed(&world_from_mesh);
    let (center, size) = center_and_size(&mesh_world);
    plan_in_world(&mesh_world, center, size, &world_from_mesh, cfg)
}
