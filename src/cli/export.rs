//! `hfguide export SCENE --out DIR [--solver NAME]`: the HF1 and HF2 systems in Matrix
//! Market, with a validated solution of each.

use std::io::Write;
use std::path::{Path, PathBuf};

use hfguide_solvers::SolveInfo;

use crate::plan::config::check_solver;
use crate::report::bench::{BenchScene, Problem};
use crate::report::matrix_market::{write_symmetric_matrix, write_vector};
use crate::report::output::Outputs;

use super::{load_scene, prepare_out_dir, CliError, PlannerOverrides};

/// Arguments of `hfguide export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Output directory for hf1_A.mtx, hf1_b.mtx, hf1_x.mtx, hf1_cells.mtx and the same
    /// for hf2.
    #[arg(long)]
    pub out: PathBuf,
    /// Solver of the exported x, validated as `plan` validates a field [default: the
    /// scene's solver]. The systems themselves are those of the scene as planned with its
    /// own solver.
    #[arg(long)]
    pub solver: Option<String>,
    /// Maximum level (overrides the scene's).
    #[arg(long = "max-level")]
    pub max_level: Option<i64>,
}

/// One file to write: its name and what writes its text.
type Writer<'a> = Box<dyn Fn(&mut dyn Write) -> std::io::Result<()> + 'a>;

/// Runs `hfguide export`.
pub fn run(args: ExportArgs) -> Result<(), CliError> {
    let overrides = PlannerOverrides {
        solver: None,
        max_level: args.max_level,
    };
    let (scene, config) = load_scene(&args.scene, &overrides)?;
    let solver = match &args.solver {
        Some(name) => {
            check_solver(name).map_err(|m| CliError::input(format!("--solver {m}")))?;
            name.clone()
        }
        None => config.solver.clone(),
    };
    if args.out.exists() && !args.out.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            args.out.display()
        )));
    }
    let prepared = BenchScene::prepare(&scene, &config).map_err(CliError::failed)?;
    let params = config.solve_params();
    let mut solutions = Vec::new();
    for problem in &prepared.problems {
        solutions.push(solve(&prepared, problem, &solver, &params)?);
    }
    let mut files: Vec<(String, Writer)> = Vec::new();
    let mut summary = Vec::new();
    for (problem, (x, info)) in prepared.problems.iter().zip(&solutions) {
        let field = problem.field.to_string().to_lowercase();
        let a = &problem.system.matrix;
        let comment = format!(
            "hfguide {}: scene {} ({}), d = {}, max_level = {}, {} cells, {} unknowns\n\
             A x = b with A SPD (eq. 4-6 scaled by 2 deg_j / (1 + T_j)); the cell of each unknown is in {field}_cells.mtx",
            problem.field,
            scene.name,
            scene.source.display(),
            scene.dimension,
            config.max_level,
            prepared.cells,
            a.n(),
        );
        let x_comment = format!(
            "{comment}\nx: {solver} solution (tolerance {:e}; scaled residual max_j |b - A x|_j / a_jj = {:.3e}, {} iterations), \
             validated (eq. 4-6 at every cell, steepest descent)",
            params.tolerance, info.residual, info.iterations
        );
        summary.push(format!(
            "{} {solver}: scaled residual {:.3e} (tolerance {:e}), {} iterations",
            problem.field, info.residual, params.tolerance, info.iterations
        ));
        let rhs = &problem.system.rhs;
        let cells: Vec<f64> = problem.system.unknowns.iter().map(|&c| c as f64).collect();
        let c = comment.clone();
        files.push((
            format!("{field}_A.mtx"),
            Box::new(move |w| write_symmetric_matrix(w, a, &c)),
        ));
        let c = comment.clone();
        files.push((
            format!("{field}_b.mtx"),
            Box::new(move |w| write_vector(w, rhs, &c)),
        ));
        files.push((
            format!("{field}_x.mtx"),
            Box::new(move |w| write_vector(w, x, &x_comment)),
        ));
        files.push((
            format!("{field}_cells.mtx"),
            Box::new(move |w| write_vector(w, &cells, "cell id (plan.json) of each unknown")),
        ));
    }
    prepare_out_dir(&args.out)?;
    write_all(&args.out, &files)?;
    println!(
        "wrote {} files to {} ({} cells; HF1 {} unknowns, HF2 {} unknowns)\n  {}",
        files.len(),
        args.out.display(),
        prepared.cells,
        prepared.problems[0].system.matrix.n(),
        prepared.problems[1].system.matrix.n(),
        summary.join("\n  ")
    );
    Ok(())
}

/// Solves `problem` with solver `name` from zero and validates the field as the planner
/// does; a failure or an invalid field is a failed export (exit 1).
fn solve(
    prepared: &BenchScene,
    problem: &Problem,
    name: &str,
    params: &hfguide_solvers::SolveParams,
) -> Result<(Vec<f64>, SolveInfo), CliError> {
    let mut solver = hfguide_solvers::by_name(name, params.clone())
        .ok_or_else(|| CliError::input(format!("--solver: {name:?} is not a known solver")))?;
    let a = &problem.system.matrix;
    let mut x = vec![0.0; a.n()];
    let info = solver
        .setup(a)
        .and_then(|_| solver.solve(a, &problem.system.rhs, &mut x))
        .map_err(|e| CliError::failed(format!("{}: {e}; nothing written", problem.field)))?;
    prepared.check(problem, &x).map_err(|why| {
        CliError::failed(format!(
            "{} from solver {name} is not a valid field: {why}; nothing written \
             (try --solver cholesky or a smaller tolerance)",
            problem.field
        ))
    })?;
    Ok((x, info))
}

/// Writes every file beside its final name first, then renames them all: a failure
/// leaves none of them behind.
fn write_all(dir: &Path, files: &[(String, Writer)]) -> Result<(), CliError> {
    let mut outputs = Outputs::new();
    for (name, write) in files {
        outputs
            .file(&dir.join(name), |w| write(w))
            .map_err(CliError::input)?;
    }
    outputs.commit().map_err(CliError::input)
}
