//! `colmin.VectorEnv`: many worlds of one scenario stepped in one call, on Rust threads (the
//! Python interpreter released meanwhile), with the observations, rewards and ends returned as
//! numpy arrays of shape `(num_envs, agents, ...)`. A world whose episode ends is started again
//! at once with its next seed (its observation in the returned arrays is the new episode's
//! first); the ended episode's result is returned beside.

use crate::episode::{agents_arg, json_to_py, observe_all};
use crate::err;
use crate::settings::{self, Args};
use crate::world::{self, ActionKind, EnvCore, Settings, EGO, OBJ};
use colmin_bench::episode::ExternalAction;
use numpy::ndarray::Array;
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArray4, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyList;
use rayon::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard};

/// What the worlds of a vector environment keep between calls.
struct Worlds {
    cores: Vec<EnvCore>,
    /// Episodes started so far by each world.
    episodes: Vec<u64>,
}

/// Many worlds of one scenario; see the module's documentation.
#[pyclass(module = "colmin._colmin")]
pub struct VectorEnv {
    worlds: Mutex<Worlds>,
    settings: Arc<Settings>,
    seed: u64,
    pool: rayon::ThreadPool,
    cav_names: Vec<String>,
}

/// The seed of world `e`'s `j`-th episode (from 0): the worlds' episodes take the seeds
/// `seed, seed + 1, ...` between them without repeating one.
fn episode_seed(seed: u64, num_envs: usize, e: usize, j: u64) -> u64 {
    seed.wrapping_add(e as u64).wrapping_add(j.wrapping_mul(num_envs as u64))
}

type StepArrays<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray4<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyList>,
);

impl VectorEnv {
    fn worlds(&self) -> MutexGuard<'_, Worlds> {
        self.worlds.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The actions from a numpy array (or anything numpy reads): `(num_envs, agents)` intents
    /// or `(num_envs, agents, 2)` controls.
    fn actions(&self, py: Python<'_>, actions: &Bound<'_, PyAny>, n_envs: usize) -> PyResult<Vec<ExternalAction>> {
        let n = self.settings.controlled.len();
        let np = py.import("numpy")?;
        let out = match self.settings.action {
            ActionKind::Intent => {
                let a = np.call_method1("asarray", (actions,))?;
                let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
                if !matches!(kind.as_str(), "i" | "u") {
                    return Err(err(format!(
                        "actions: expected integer intents of shape ({n_envs}, {n}), got dtype kind `{kind}`"
                    )));
                }
                let a = np.call_method1("asarray", (a, "int64"))?;
                let a: PyReadonlyArrayDyn<'_, i64> = a.extract()?;
                if a.shape() != [n_envs, n] {
                    return Err(err(format!("actions: expected shape ({n_envs}, {n}), got {:?}", a.shape())));
                }
                let mut out = Vec::with_capacity(n_envs * n);
                for (idx, &code) in a.as_array().iter().enumerate() {
                    let i =
                        world::intent_of(code).map_err(|e| err(format!("actions[{}, {}]: {e}", idx / n, idx % n)))?;
                    out.push(ExternalAction::Intent(i));
                }
                out
            }
            ActionKind::Control => {
                let a = np.call_method1("asarray", (actions, "float64"))?;
                let a: PyReadonlyArrayDyn<'_, f64> = a.extract()?;
                if a.shape() != [n_envs, n, 2] {
                    return Err(err(format!("actions: expected shape ({n_envs}, {n}, 2), got {:?}", a.shape())));
                }
                let v: Vec<f64> = a.as_array().iter().copied().collect();
                let mut out = Vec::with_capacity(n_envs * n);
                for (idx, pair) in v.chunks_exact(2).enumerate() {
                    let c = world::control_of(pair[0], pair[1])
                        .map_err(|e| err(format!("actions[{}, {}]: {e}", idx / n, idx % n)))?;
                    out.push(c);
                }
                out
            }
        };
        Ok(out)
    }
}

/// A `(worlds, agents)` array of one value per agent of each world.
fn grid<T: numpy::Element>(py: Python<'_>, e: usize, a: usize, v: Vec<T>) -> PyResult<Bound<'_, PyArray2<T>>> {
    Ok(Array::from_shape_vec((e, a), v).map_err(|x| err(x.to_string()))?.into_pyarray(py))
}

/// The observations of every agent of every world, `(ego, objects)`: `(worlds, agents, EGO)` and
/// `(worlds, agents, max_objects, OBJ)`.
type Observations<'py> = (Bound<'py, PyArray3<f32>>, Bound<'py, PyArray4<f32>>);

fn arrays<'py>(
    py: Python<'py>,
    e: usize,
    a: usize,
    m: usize,
    ego: Vec<f32>,
    objects: Vec<f32>,
) -> PyResult<Observations<'py>> {
    let ego = Array::from_shape_vec((e, a, EGO), ego).map_err(|x| err(x.to_string()))?;
    let objects = Array::from_shape_vec((e, a, m, OBJ), objects).map_err(|x| err(x.to_string()))?;
    Ok((ego.into_pyarray(py), objects.into_pyarray(py)))
}

#[pymethods]
impl VectorEnv {
    #[new]
    #[pyo3(signature = (scenario, num_envs, *, traffic="none", seed=0, coordinator="rule", config=None, models=None, agents=None, action_type="intent", max_objects=16, threads=None))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments
    fn new(
        scenario: &str,
        num_envs: usize,
        traffic: &str,
        seed: u64,
        coordinator: &str,
        config: Option<String>,
        models: Option<String>,
        agents: Option<&Bound<'_, PyAny>>,
        action_type: &str,
        max_objects: usize,
        threads: Option<usize>,
    ) -> PyResult<VectorEnv> {
        if num_envs == 0 || num_envs > 65_536 {
            return Err(err(format!("num_envs {num_envs}: must be 1..=65536")));
        }
        // Every CAV by default: a vector environment is for training.
        let controlled = match agents {
            None => None,
            Some(a) => agents_arg(Some(a))?,
        };
        let args = Args {
            scenario: scenario.to_string(),
            traffic: traffic.to_string(),
            coordinator: coordinator.to_string(),
            config,
            models,
            controlled,
            action: action_type.to_string(),
            max_objects,
            record: false,
        };
        let settings = settings::settings(&args).map_err(err)?;
        if settings.controlled.is_empty() {
            return Err(err("agents: a vector environment needs at least one agent".to_string()));
        }
        let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.clamp(1, 256))
            .build()
            .map_err(|e| err(format!("threads: {e}")))?;
        let cores: Result<Vec<EnvCore>, String> = pool.install(|| {
            (0..num_envs)
                .into_par_iter()
                .map(|e| EnvCore::new(Arc::clone(&settings), episode_seed(seed, num_envs, e, 0)))
                .collect()
        });
        let cores = cores.map_err(err)?;
        let cav_names = cores
            .first()
            .map(|c| {
                let e = c.settings.scenario.instantiate_with(c.settings.traffic, 0, c.settings.config.sim.clone());
                e.map(|e| e.cavs.into_iter().map(|c| c.name).collect()).unwrap_or_default()
            })
            .unwrap_or_default();
        Ok(VectorEnv {
            worlds: Mutex::new(Worlds { cores, episodes: vec![1; num_envs] }),
            settings,
            seed,
            pool,
            cav_names,
        })
    }

    /// Starts every world again (world `e` with `seed + e`; default: the seed given at
    /// construction) and returns the observations `(ego, objects)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<Observations<'py>> {
        let seed = seed.unwrap_or(self.seed);
        let mut w = self.worlds();
        let n_envs = w.cores.len();
        let (a, m) = (self.settings.controlled.len(), self.settings.max_objects);
        let mut ego = vec![0f32; n_envs * a * EGO];
        let mut objects = vec![0f32; n_envs * a * m * OBJ];
        let worlds: &mut Worlds = &mut w;
        let r: Result<(), String> = py.detach(|| {
            self.pool.install(|| {
                worlds
                    .cores
                    .par_iter_mut()
                    .zip(ego.par_chunks_mut(a * EGO).zip(objects.par_chunks_mut(a * m * OBJ)))
                    .enumerate()
                    .try_for_each(|(e, (core, (eg, ob)))| {
                        core.reset(episode_seed(seed, n_envs, e, 0))?;
                        observe_all(core, eg, ob);
                        Ok(())
                    })
            })
        });
        r.map_err(err)?;
        w.episodes.iter_mut().for_each(|j| *j = 1);
        arrays(py, n_envs, a, m, ego, objects)
    }

    /// One step of every world: `actions` of shape `(num_envs, agents)` (intents) or
    /// `(num_envs, agents, 2)` (controls; an agent that no longer drives ignores its action).
    /// Returns (ego, objects, rewards, terminated, truncated, finished): `finished` lists
    /// `(world, result)` for each world whose episode ended in this step (and was started again).
    fn step<'py>(&self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<StepArrays<'py>> {
        let mut w = self.worlds();
        let n_envs = w.cores.len();
        let actions = self.actions(py, actions, n_envs)?;
        let (a, m) = (self.settings.controlled.len(), self.settings.max_objects);
        let mut ego = vec![0f32; n_envs * a * EGO];
        let mut objects = vec![0f32; n_envs * a * m * OBJ];
        let mut rewards = vec![0f32; n_envs * a];
        let mut terminated = vec![false; n_envs * a];
        let mut truncated = vec![false; n_envs * a];
        let seed = self.seed;
        let worlds: &mut Worlds = &mut w;
        let finished: Result<Vec<Option<(usize, String)>>, String> = py.detach(|| {
            let Worlds { cores, episodes } = worlds;
            self.pool.install(|| {
                cores
                    .par_iter_mut()
                    .zip(episodes.par_iter_mut())
                    .zip(ego.par_chunks_mut(a * EGO).zip(objects.par_chunks_mut(a * m * OBJ)))
                    .zip(rewards.par_chunks_mut(a).zip(terminated.par_chunks_mut(a)))
                    .zip(truncated.par_chunks_mut(a).zip(actions.par_chunks(a)))
                    .enumerate()
                    .map(|(e, ((((core, j), (eg, ob)), (rw, te)), (tr, act)))| {
                        let mine: Vec<Option<ExternalAction>> = act.iter().map(|&x| Some(x)).collect();
                        let out = core.step(&mine);
                        for i in 0..a {
                            rw[i] = out.rewards[i] as f32;
                            te[i] = out.terminated[i];
                            tr[i] = out.truncated[i];
                        }
                        let mut done = None;
                        if core.ended() {
                            let text = core
                                .result
                                .as_ref()
                                .map(serde_json::to_string)
                                .transpose()
                                .map_err(|x| x.to_string())?;
                            done = Some((e, text.unwrap_or_default()));
                            core.reset(episode_seed(seed, n_envs, e, *j))?;
                            *j += 1;
                        }
                        observe_all(core, eg, ob);
                        Ok(done)
                    })
                    .collect()
            })
        });
        let finished = finished.map_err(err)?;
        let list = PyList::empty(py);
        for (e, text) in finished.into_iter().flatten() {
            list.append((e, json_to_py(py, &text)?))?;
        }
        let (ego, objects) = arrays(py, n_envs, a, m, ego, objects)?;
        let rewards = grid(py, n_envs, a, rewards)?;
        let terminated = grid(py, n_envs, a, terminated)?;
        let truncated = grid(py, n_envs, a, truncated)?;
        Ok((ego, objects, rewards, terminated, truncated, list))
    }

    /// Which agents of which worlds still drive, `(num_envs, agents)`.
    #[getter]
    fn alive<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let w = self.worlds();
        let a = self.settings.controlled.len();
        let v: Vec<bool> = w.cores.iter().flat_map(|c| (0..a).map(|i| c.live(i))).collect();
        grid(py, w.cores.len(), a, v)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.worlds().cores.len()
    }

    /// The CAVs the actions drive, in the order of the actions' second axis.
    #[getter]
    fn agents(&self) -> Vec<String> {
        self.settings.controlled.iter().filter_map(|&k| self.cav_names.get(k).cloned()).collect()
    }

    #[getter]
    fn action_type(&self) -> &'static str {
        self.settings.action.name()
    }

    #[getter]
    fn max_objects(&self) -> usize {
        self.settings.max_objects
    }

    #[getter]
    fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }
}
