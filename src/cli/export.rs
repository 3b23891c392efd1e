//! `hfguide export SCENE --out DIR`: the HF1 and HF2 systems in Matrix Market.

use std::path::PathBuf;

use crate::report::bench::BenchScene;
use crate::report::matrix_market::{symmetric_matrix, vector};
use crate::report::plan_json::write_atomically;

use super::{load_scene, prepare_out_dir, CliError, PlannerOverrides};

/// Arguments of `hfguide export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Output directory for hf1_A.mtx, hf1_b.mtx, hf1_x.mtx and the same for hf2.
    #[arg(long)]
    pub out: PathBuf,
    /// Maximum level (overrides the scene's).
    #[arg(long = "max-level")]
    pub max_level: Option<i64>,
}

/// Runs `hfguide export`.
pub fn run(args: ExportArgs) -> Result<(), CliError> {
    let overrides = PlannerOverrides {
        solver: None,
        max_level: args.max_level,
    };
    let (scene, config) = load_scene(&args.scene, &overrides)?;
    if args.out.exists() && !args.out.is_dir() {
        return Err(CliError::input(format!(
            "--out {} exists and is not a directory",
            args.out.display()
        )));
    }
    let prepared = BenchScene::prepare(&scene, &config).map_err(CliError::failed)?;
    let mut files: Vec<(String, String)> = Vec::new();
    for problem in &prepared.problems {
        let field = problem.field.to_string().to_lowercase();
        let mut solver = hfguide_solvers::by_name("cholesky", config.solve_params())
            .ok_or_else(|| CliError::failed("the cholesky solver is missing"))?;
        let a = &problem.system.matrix;
        let mut x = vec![0.0; a.n()];
        solver
            .setup(a)
            .and_then(|_| solver.solve(a, &problem.system.rhs, &mut x))
            .map_err(|e| CliError::failed(format!("{}: {e}", problem.field)))?;
        if !prepared.validate(problem, &x) {
            return Err(CliError::failed(format!(
                "{}: the direct solution is not a valid field; refusing to export it as the reference",
                problem.field
            )));
        }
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
        files.push((format!("{field}_A.mtx"), symmetric_matrix(a, &comment)));
        files.push((
            format!("{field}_b.mtx"),
            vector(&problem.system.rhs, &comment),
        ));
        files.push((
            format!("{field}_x.mtx"),
            vector(
                &x,
                &format!("{comment}\nx: sparse Cholesky solution, validated"),
            ),
        ));
        files.push((
            format!("{field}_cells.mtx"),
            vector(
                &problem
                    .system
                    .unknowns
                    .iter()
                    .map(|&c| c as f64)
                    .collect::<Vec<_>>(),
                "cell id (plan.json) of each unknown",
            ),
        ));
    }
    prepare_out_dir(&args.out)?;
    for (name, text) in &files {
        let path = args.out.join(name);
        write_atomically(&path, text.as_bytes())
            .map_err(|e| CliError::input(format!("cannot write {}: {e}", path.display())))?;
    }
    println!(
        "wrote {} files to {} ({} cells; HF1 {} unknowns, HF2 {} unknowns)",
        files.len(),
        args.out.display(),
        prepared.cells,
        prepared.problems[0].system.matrix.n(),
        prepared.problems[1].system.matrix.n()
    );
    Ok(())
}
