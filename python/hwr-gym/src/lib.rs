//! `hwr_gym._core`: the `env` crate's point-robot world behind PyO3. Every rule (levels, start
//! and goal draws, the step, rewards, collision, the time limit, the test episodes, both
//! straight-line tests) is the Rust world's own code; this file only draws episodes in the order
//! the `hwr` commands draw them and converts values. The Gymnasium environment around it is
//! `python/hwr_gym/env.py`.
//!
//! Episode order (what makes the episodes the same as the commands' for the same seed):
//! - training rules (`test_rules = false`), as `hwr episodes --level L --seed S --workspaces W`:
//!   the buffer `WorkspaceBuffer::generate(L, W, S)` (or of `buffer_seed`), one ChaCha8 stream
//!   `measure::stream(S, 1)`; each episode samples a workspace, then its start and goal
//!   (`Env::in_workspace`), then one u64 (the seed `hwr episodes` gives the episode's random
//!   policy; reported as `policy_seed`).
//! - test rules (`test_rules = true`), as `hwr episodes --test ...`: the bases
//!   `TestLevel::generate(L, W, S, L.default_goal_cap())` (with `held_out`, the evaluator's
//!   `TestLevel::held_out`, the test buffer of `buffer_seed`), the episodes in the order of
//!   `TestLevel::episodes(n, S)` (checked on construction against that function).

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use env::level::{TestLevel, WorkspaceBuffer};
use env::measure::stream;
use env::world::{MAX_STEPS, RADIUS, REWARD_COLLISION, REWARD_GOAL, REWARD_STEP};
use env::{Env, EnvError, Episode, Grid, Level, Outcome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The shipped CAE weights, so the package needs no checkout at run time.
static CAE_WEIGHTS: &[u8] = include_bytes!("../../../assets/cae.safetensors");

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn env_error(e: EnvError) -> PyErr {
    match e {
        EnvError::EpisodeOver => PyRuntimeError::new_err(e.to_string()),
        EnvError::NoStartGoal | EnvError::EmptyBuffer => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn parse_level(name: &str) -> PyResult<Level> {
    name.parse::<Level>().map_err(value_error)
}

fn grid_from_bytes(bytes: &[u8]) -> PyResult<Grid> {
    Grid::from_bytes(bytes).map_err(value_error)
}

/// The ChaCha8 stream `TestLevel::episodes(n, seed)` draws its episodes from (seeded by the
/// evaluation seed and the level's name). `World::new` checks it against that function.
fn test_stream(level: Level, seed: u64) -> ChaCha8Rng {
    let salt = level
        .name()
        .bytes()
        .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    ChaCha8Rng::seed_from_u64(seed ^ salt)
}

enum Source {
    Training {
        buffer: WorkspaceBuffer,
        rng: ChaCha8Rng,
    },
    Test {
        test: TestLevel,
        rng: ChaCha8Rng,
    },
}

/// What `reset` drew: where the episode runs.
struct Drawn {
    env: Env,
    index: Option<usize>,
    policy_seed: Option<u64>,
}

/// One stream of episodes of one level, and the episode being flown.
#[pyclass(module = "hwr_gym._core")]
struct World {
    level: Level,
    workspaces: usize,
    buffer_seed: Option<u64>,
    test_rules: bool,
    held_out: bool,
    raw_steps: bool,
    source: Source,
    env: Option<Env>,
    index: Option<usize>,
    policy_seed: Option<u64>,
}

impl World {
    fn make_source(&self, seed: u64) -> PyResult<Source> {
        let base_seed = self.buffer_seed.unwrap_or(seed);
        let level = self.level;
        if self.test_rules {
            let cap = level.default_goal_cap();
            let test = if self.held_out {
                TestLevel::held_out(level, self.workspaces, base_seed, cap)
            } else {
                TestLevel::generate(level, self.workspaces, base_seed, cap)
            };
            // The stream must be the one `TestLevel::episodes` draws from.
            let mut rng = test_stream(level, seed);
            let want = test.episodes(2, seed).map_err(env_error)?;
            for w in &want {
                let got = test.draw(&mut rng).map_err(env_error)?;
                if &got != w {
                    return Err(PyRuntimeError::new_err(
                        "internal: the test-episode stream differs from TestLevel::episodes",
                    ));
                }
            }
            Ok(Source::Test {
                test,
                rng: test_stream(level, seed),
            })
        } else {
            Ok(Source::Training {
                buffer: WorkspaceBuffer::generate(level, self.workspaces, base_seed),
                rng: stream(seed, 1),
            })
        }
    }

    fn draw(&mut self) -> PyResult<Drawn> {
        let raw = self.raw_steps;
        match &mut self.source {
            Source::Training { buffer, rng } => {
                let (i, ws) = buffer.sample(rng);
                let env = Env::in_workspace(ws, rng).map_err(env_error)?;
                let policy_seed: u64 = rng.random();
                Ok(Drawn {
                    env: env.with_raw_steps(raw),
                    index: Some(i),
                    policy_seed: Some(policy_seed),
                })
            }
            Source::Test { test, rng } => {
                let t = test.draw(rng).map_err(env_error)?;
                Ok(Drawn {
                    env: t.env().map_err(env_error)?.with_raw_steps(raw),
                    index: Some(t.index),
                    policy_seed: None,
                })
            }
        }
    }

    fn current(&self) -> PyResult<&Env> {
        self.env
            .as_ref()
            .ok_or_else(|| PyRuntimeError::new_err("call reset before stepping"))
    }

    fn start_episode(&mut self, d: Drawn) {
        self.env = Some(d.env);
        self.index = d.index;
        self.policy_seed = d.policy_seed;
    }
}

type ResetOut<'py> = (
    (f64, f64),
    (f64, f64),
    Bound<'py, PyBytes>,
    Option<usize>,
    u64,
    bool,
    bool,
    Option<u64>,
);

type StepOut = (
    f64,
    f64,
    f64,
    bool,
    bool,
    Option<&'static str>,
    u32,
    f64,
    f64,
);

fn outcome_name(o: Option<Outcome>) -> Option<&'static str> {
    o.map(Outcome::name)
}

#[pymethods]
impl World {
    /// `World(level, seed, workspaces=100, buffer_seed=None, test_rules=False, held_out=False,
    /// raw_steps=False)`. See the module docs for the episode order.
    #[new]
    #[pyo3(signature = (level, seed, workspaces=100, buffer_seed=None, test_rules=false, held_out=false, raw_steps=false))]
    fn new(
        level: &str,
        seed: u64,
        workspaces: usize,
        buffer_seed: Option<u64>,
        test_rules: bool,
        held_out: bool,
        raw_steps: bool,
    ) -> PyResult<World> {
        let level = parse_level(level)?;
        if workspaces == 0 {
            return Err(PyValueError::new_err("workspaces must be at least 1"));
        }
        if held_out && !test_rules {
            return Err(PyValueError::new_err(
                "held_out (the evaluator's test buffer) needs test_rules=True",
            ));
        }
        let mut w = World {
            level,
            workspaces,
            buffer_seed,
            test_rules,
            held_out,
            raw_steps,
            // Replaced at once below.
            source: Source::Training {
                buffer: WorkspaceBuffer {
                    level,
                    workspaces: Vec::new(),
                },
                rng: stream(0, 1),
            },
            env: None,
            index: None,
            policy_seed: None,
        };
        w.source = w.make_source(seed)?;
        Ok(w)
    }

    /// Starts the next episode of the stream; with `seed`, first restarts the stream from that
    /// seed (and, without a fixed `buffer_seed`, rebuilds the workspaces from it). Returns
    /// (start, goal, grid bytes, workspace index, workspace seed, sl_box, sl_physical,
    /// policy_seed).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<ResetOut<'py>> {
        if let Some(s) = seed {
            self.source = self.make_source(s)?;
        }
        let d = self.draw()?;
        self.start_episode(d);
        self.describe(py)
    }

    /// Starts an episode in `grid` (1024 bytes, row-major `y * 32 + x`, 1 = obstacle) from
    /// `start` to `goal` (cells), as `Env::new` allows it. The stream is not advanced.
    fn reset_to<'py>(
        &mut self,
        py: Python<'py>,
        grid: &[u8],
        start: (f64, f64),
        goal: (f64, f64),
    ) -> PyResult<ResetOut<'py>> {
        let g = grid_from_bytes(grid)?;
        let env = Env::new(g, self.level, 0, [start.0, start.1], [goal.0, goal.1])
            .map_err(env_error)?
            .with_raw_steps(self.raw_steps);
        self.start_episode(Drawn {
            env,
            index: None,
            policy_seed: None,
        });
        self.describe(py)
    }

    /// The current episode as `reset` returns it.
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<ResetOut<'py>> {
        let e = self.current()?;
        let (s, g, grid) = (e.start(), e.goal(), e.grid());
        Ok((
            (s[0], s[1]),
            (g[0], g[1]),
            PyBytes::new(py, &grid.to_bytes()),
            self.index,
            e.seed(),
            env::sl_box(grid, s, g),
            env::sl_physical(grid, s, g),
            self.policy_seed,
        ))
    }

    /// One step with action (ax, ay). Returns (x, y, reward, terminal, truncated, outcome or
    /// None, steps so far, applied step x, applied step y).
    fn step(&mut self, ax: f64, ay: f64) -> PyResult<StepOut> {
        let e = self
            .env
            .as_mut()
            .ok_or_else(|| PyRuntimeError::new_err("call reset before stepping"))?;
        let s = e.step([ax, ay]).map_err(env_error)?;
        Ok((
            s.position[0],
            s.position[1],
            s.reward as f64,
            s.terminal,
            s.truncated,
            outcome_name(s.outcome),
            s.t,
            s.action[0],
            s.action[1],
        ))
    }

    #[getter]
    fn position(&self) -> PyResult<(f64, f64)> {
        let p = self.current()?.position();
        Ok((p[0], p[1]))
    }

    #[getter]
    fn steps(&self) -> PyResult<u32> {
        Ok(self.current()?.steps())
    }

    #[getter]
    fn done(&self) -> PyResult<bool> {
        Ok(self.current()?.is_done())
    }

    #[getter]
    fn level(&self) -> &'static str {
        self.level.name()
    }

    #[getter]
    fn raw_steps(&self) -> bool {
        self.raw_steps
    }

    #[getter]
    fn test_rules(&self) -> bool {
        self.test_rules
    }

    #[getter]
    fn held_out(&self) -> bool {
        self.held_out
    }

    #[getter]
    fn workspaces(&self) -> usize {
        self.workspaces
    }

    #[getter]
    fn goal_cap(&self) -> Option<f64> {
        if self.test_rules {
            self.level.default_goal_cap()
        } else {
            None
        }
    }
}

/// The report's straight-line test (clearance-box walk), `env::sl_box`.
#[pyfunction]
fn sl_box(grid: &[u8], start: (f64, f64), goal: (f64, f64)) -> PyResult<bool> {
    Ok(env::sl_box(
        &grid_from_bytes(grid)?,
        [start.0, start.1],
        [goal.0, goal.1],
    ))
}

/// The straight policy under the collision rule, `env::sl_physical`.
#[pyfunction]
fn sl_physical(grid: &[u8], start: (f64, f64), goal: (f64, f64)) -> PyResult<bool> {
    Ok(env::sl_physical(
        &grid_from_bytes(grid)?,
        [start.0, start.1],
        [goal.0, goal.1],
    ))
}

/// Replays one episode JSONL line in the Rust world (`Episode::validate`): raises ValueError
/// saying where it differs.
#[pyfunction]
fn validate_episode(line: &str) -> PyResult<()> {
    let ep: Episode = serde_json::from_str(line).map_err(value_error)?;
    ep.validate().map_err(value_error)
}

/// The shipped CAE's safetensors bytes (`assets/cae.safetensors`, built into the module).
#[pyfunction]
fn cae_weights(py: Python<'_>) -> Bound<'_, PyBytes> {
    PyBytes::new(py, CAE_WEIGHTS)
}

/// The level names.
#[pyfunction]
fn levels() -> Vec<&'static str> {
    Level::ALL.iter().map(|l| l.name()).collect()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<World>()?;
    m.add_function(wrap_pyfunction!(sl_box, m)?)?;
    m.add_function(wrap_pyfunction!(sl_physical, m)?)?;
    m.add_function(wrap_pyfunction!(validate_episode, m)?)?;
    m.add_function(wrap_pyfunction!(cae_weights, m)?)?;
    m.add_function(wrap_pyfunction!(levels, m)?)?;
    m.add("RADIUS", RADIUS)?;
    m.add("MAX_STEPS", MAX_STEPS)?;
    m.add("REWARD_GOAL", REWARD_GOAL as f64)?;
    m.add("REWARD_COLLISION", REWARD_COLLISION as f64)?;
    m.add("REWARD_STEP", REWARD_STEP as f64)?;
    m.add("GRID_SIZE", env::grid::SIZE)?;
    Ok(())
}
