//! `colmin.Episode`: one world from Python, stepped decision point by decision point. The
//! PettingZoo and Gymnasium environments of the `colmin` package wrap it.

use crate::settings::{self, Args};
use crate::world::{self, ActionKind, EnvCore, Settings, EGO, OBJ};
use crate::{err, render};
use colmin_bench::episode::ExternalAction;
use numpy::ndarray::Array;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyString;
use std::sync::{Arc, Mutex, MutexGuard};

/// Observations of every agent: ego rows `(agents, EGO)` and object rows `(agents, max_objects, OBJ)`.
pub type Obs<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray3<f32>>);

/// The agents an `agents=` argument names: `None` none, `"all"` every CAV, a list those CAVs.
pub fn agents_arg(agents: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Vec<String>>> {
    match agents {
        None => Ok(Some(Vec::new())),
        Some(a) if a.is_none() => Ok(Some(Vec::new())),
        Some(a) if a.is_instance_of::<PyString>() => match a.extract::<String>()?.as_str() {
            "all" => Ok(None),
            other => Ok(Some(vec![other.to_string()])),
        },
        Some(a) => a.extract::<Vec<String>>().map(Some).map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(
                "agents: expected \"all\", None, or a list of CAV names (\"cav1\", ...)",
            )
        }),
    }
}

/// One world of a scenario: the CAVs named in `agents` are driven by the actions given to
/// [`Episode::step`], the others by `coordinator`.
#[pyclass(module = "colmin._colmin")]
pub struct Episode {
    core: Mutex<EnvCore>,
    settings: Arc<Settings>,
    cav_names: Vec<String>,
}

impl Episode {
    fn core(&self) -> MutexGuard<'_, EnvCore> {
        self.core.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Every agent's observation rows of `core`.
pub fn observe_all(core: &mut EnvCore, ego: &mut [f32], objects: &mut [f32]) {
    let n_obj = core.settings.max_objects * OBJ;
    for (i, (e, o)) in ego.chunks_exact_mut(EGO).zip(objects.chunks_exact_mut(n_obj)).enumerate() {
        core.observe(i, e, o);
    }
}

/// The actions of one step from Python: one per agent (`None` for an agent that no longer
/// drives, or to keep its last action), checked.
fn actions_of(
    settings: &Settings,
    names: &[String],
    actions: &Bound<'_, PyAny>,
) -> PyResult<Vec<Option<ExternalAction>>> {
    let list = actions.extract::<Vec<Bound<'_, PyAny>>>().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err("actions: expected a sequence with one action per agent")
    })?;
    if list.len() != settings.controlled.len() {
        return Err(err(format!("actions: {} given for {} agents", list.len(), settings.controlled.len())));
    }
    let mut out = Vec::with_capacity(list.len());
    for (a, &k) in list.iter().zip(&settings.controlled) {
        let name = names.get(k).map_or("?", String::as_str);
        if a.is_none() {
            out.push(None);
            continue;
        }
        let action = match settings.action {
            ActionKind::Intent => {
                let code = a.extract::<i64>().map_err(|_| {
                    err(format!("{name}: action {} is not an intent (0 STOP, 1 SLOWER, 2 KEEP, 3 FASTER)", repr(a)))
                })?;
                ExternalAction::Intent(world::intent_of(code).map_err(|e| err(format!("{name}: {e}")))?)
            }
            ActionKind::Control => {
                let v = a
                    .extract::<Vec<f64>>()
                    .ok()
                    .filter(|v| v.len() == 2)
                    .ok_or_else(|| err(format!("{name}: action {} is not [accel, steer]", repr(a))))?;
                world::control_of(v[0], v[1]).map_err(|e| err(format!("{name}: {e}")))?
            }
        };
        out.push(Some(action));
    }
    Ok(out)
}

fn repr(a: &Bound<'_, PyAny>) -> String {
    a.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into())
}

/// A Python object from JSON text (`json.loads`).
pub fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// The results line of a finished episode, as `colmin run --out` writes it (without the time
/// lost against free flow, which `colmin run` adds).
pub fn result_json(r: &colmin_bench::episode::EpisodeResult) -> PyResult<String> {
    serde_json::to_string(r).map_err(|e| err(e.to_string()))
}

#[pymethods]
impl Episode {
    #[new]
    #[pyo3(signature = (scenario, *, traffic="none", seed=0, coordinator="rule", config=None, models=None, agents=None, action_type="intent", max_objects=16, record=false))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments
    fn new(
        scenario: &str,
        traffic: &str,
        seed: u64,
        coordinator: &str,
        config: Option<String>,
        models: Option<String>,
        agents: Option<&Bound<'_, PyAny>>,
        action_type: &str,
        max_objects: usize,
        record: bool,
    ) -> PyResult<Episode> {
        let args = Args {
            scenario: scenario.to_string(),
            traffic: traffic.to_string(),
            coordinator: coordinator.to_string(),
            config,
            models,
            controlled: agents_arg(agents)?,
            action: action_type.to_string(),
            max_objects,
            record,
        };
        let settings = settings::settings(&args).map_err(err)?;
        let core = EnvCore::new(Arc::clone(&settings), seed).map_err(err)?;
        let cav_names = core_cav_names(&settings, seed)?;
        Ok(Episode { core: Mutex::new(core), settings, cav_names })
    }

    /// Starts the episode again, with `seed` (default: the same seed), and returns the
    /// observations.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<Obs<'py>> {
        let mut core = self.core();
        let seed = seed.unwrap_or(core.seed);
        core.reset(seed).map_err(err)?;
        Ok(obs(py, &mut core))
    }

    /// The observations at the current decision point (zeros for agents no longer driving).
    fn observe<'py>(&self, py: Python<'py>) -> Obs<'py> {
        obs(py, &mut self.core())
    }

    /// One step (0.2 s of simulated time, one control period): the agents' actions apply, the
    /// world runs to the next decision point. Returns (ego, objects, rewards, terminated, truncated).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let actions = actions_of(&self.settings, &self.cav_names, actions)?;
        let mut core = self.core();
        if core.ended() {
            return Err(err("step: the episode has ended; call reset()".to_string()));
        }
        let c: &mut EnvCore = &mut core;
        let out = py.detach(|| c.step(&actions));
        let (ego, objects) = obs(py, &mut core);
        Ok((
            ego,
            objects,
            out.rewards.into_pyarray(py),
            out.terminated.into_pyarray(py),
            out.truncated.into_pyarray(py),
        ))
    }

    /// Runs the episode to its end (the agents keep their last actions) and returns its result.
    fn run<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = {
            let mut core = self.core();
            let n = self.settings.controlled.len();
            let c: &mut EnvCore = &mut core;
            py.detach(|| {
                while !c.ended() {
                    c.step(&vec![None; n]);
                }
            });
            match &core.result {
                Some(r) => result_json(r)?,
                None => return Err(err("the episode did not end".to_string())),
            }
        };
        json_to_py(py, &text)
    }

    /// Whether agent `i` (in `agents` order) still drives.
    fn live(&self, i: usize) -> bool {
        self.core().live(i)
    }

    /// The CAVs the actions drive, in the order of the actions.
    #[getter]
    fn agents(&self) -> Vec<String> {
        self.settings.controlled.iter().filter_map(|&k| self.cav_names.get(k).cloned()).collect()
    }

    /// Every CAV of the scenario.
    #[getter]
    fn cavs(&self) -> Vec<String> {
        self.cav_names.clone()
    }

    #[getter]
    fn done(&self) -> bool {
        self.core().ended()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.core().time()
    }

    #[getter]
    fn seed(&self) -> u64 {
        self.core().seed
    }

    #[getter]
    fn scenario(&self) -> String {
        self.settings.scenario.name().to_string()
    }

    #[getter]
    fn coordinator(&self) -> String {
        self.settings.method.clone()
    }

    #[getter]
    fn action_type(&self) -> &'static str {
        self.settings.action.name()
    }

    #[getter]
    fn max_objects(&self) -> usize {
        self.settings.max_objects
    }

    /// The finished episode's results line (a dict: `ds`, `rc`, `is`, `success`, `collisions`,
    /// `negotiations`, `cavs`, ...), or None while it runs.
    #[getter]
    fn result<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let text = match &self.core().result {
            Some(r) => result_json(r)?,
            None => return Ok(None),
        };
        json_to_py(py, &text).map(Some)
    }

    /// The negotiations' records of the finished episode (as in `transcripts.jsonl`), or None.
    #[getter]
    fn negotiations<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let text = match &self.core().result {
            Some(r) => serde_json::to_string(&r.records).map_err(|e| err(e.to_string()))?,
            None => return Ok(None),
        };
        json_to_py(py, &text).map(Some)
    }

    /// The current frame as an RGB array `(height, width, 3)`, uint8: the picture of the
    /// replays (`colmin render`). Needs `record=True`.
    #[pyo3(signature = (width=640))]
    fn render<'py>(&self, py: Python<'py>, width: u32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let core = self.core();
        let (h, w, rgb) = render::rgb(&core, width).map_err(err)?;
        let arr = Array::from_shape_vec((h, w, 3), rgb).map_err(|e| err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }
}

/// Every CAV's name, from a fresh instance of the scenario.
fn core_cav_names(settings: &Settings, seed: u64) -> PyResult<Vec<String>> {
    let e = settings
        .scenario
        .instantiate_with(settings.traffic, seed, settings.config.sim.clone())
        .map_err(|e| err(e.to_string()))?;
    Ok(e.cavs.into_iter().map(|c| c.name).collect())
}

fn obs<'py>(py: Python<'py>, core: &mut EnvCore) -> Obs<'py> {
    let (n, m) = (core.settings.controlled.len(), core.settings.max_objects);
    let mut ego = vec![0f32; n * EGO];
    let mut objects = vec![0f32; n * m * OBJ];
    observe_all(core, &mut ego, &mut objects);
    let ego = Array::from_shape_vec((n, EGO), ego).unwrap_or_else(|_| Array::zeros((n, EGO)));
    let objects = Array::from_shape_vec((n, m, OBJ), objects).unwrap_or_else(|_| Array::zeros((n, m, OBJ)));
    (ego.into_pyarray(py), objects.into_pyarray(py))
}

/// The names of the built-in suite's scenarios.
#[pyfunction]
pub fn scenarios() -> PyResult<Vec<String>> {
    let all = colmin_bench::suite::builtin().map_err(|e| err(e.to_string()))?;
    Ok(all.iter().map(|s| s.name().to_string()).collect())
}
