//! The `colmin` Python package's extension module, `colmin._colmin`: [`episode::Episode`] (one
//! world stepped from Python), [`vector::VectorEnv`] (many worlds stepped in one call on Rust
//! threads), the scenario list, and `negotiate` (the negotiation in-process). The Python
//! package (`python/colmin/`) builds the PettingZoo and Gymnasium environments on them.

mod episode;
mod negotiate;
mod render;
mod settings;
mod vector;
mod world;

use pyo3::prelude::*;

/// A Python `ValueError` with `msg`: what every bad argument, scenario, action or
/// configuration raises.
pub(crate) fn err(msg: impl Into<String>) -> PyErr {
    pyo3::exceptions::PyValueError::new_err(msg.into())
}

#[pymodule]
fn _colmin(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<episode::Episode>()?;
    m.add_class::<vector::VectorEnv>()?;
    m.add_function(wrap_pyfunction!(episode::scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(negotiate::negotiate, m)?)?;
    m.add("RequestError", m.py().get_type::<negotiate::RequestError>())?;
    m.add("EGO_SIZE", world::EGO)?;
    m.add("OBJECT_SIZE", world::OBJ)?;
    m.add("VERSION", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
