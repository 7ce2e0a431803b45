//! `colmin.negotiate`: the negotiation of one conflict group in this process, with the request
//! and the answer of `colmin serve`'s `POST /v1/negotiate` ([`colmin_service::negotiate`]).
//! The operator's side of the service (its configuration and the model of each role, which a
//! request's `"server"` names) is the `config` argument, built once per process.

use crate::{err, settings};
use colmin_service::ServiceContext;
use pyo3::create_exception;
use pyo3::prelude::*;

create_exception!(
    _colmin,
    RequestError,
    pyo3::exceptions::PyValueError,
    "A request colmin cannot serve: `field` names what is wrong (as the service's 400 does)."
);

/// The context for a configuration (the defaults without one). Its models come from
/// [`settings::backends`], built once per distinct configuration of models and shared with the
/// environments: a GGUF model named in it loads once per process.
fn context(config: Option<&str>) -> Result<ServiceContext, String> {
    let config = settings::config(config)?;
    let backends = settings::backends(&config)?;
    Ok(ServiceContext::new(config, backends))
}

/// Negotiates a request (JSON text, as `POST /v1/negotiate` takes it) and returns the answer
/// as JSON text. A request that cannot be served raises [`RequestError`] (a `ValueError`) with
/// its `field`, where the service answers 400; a model that fails is a recorded fallback in the
/// answer. A configuration that cannot be built raises `ValueError`.
#[pyfunction]
#[pyo3(signature = (request, config=None))]
pub fn negotiate(py: Python<'_>, request: &str, config: Option<&str>) -> PyResult<String> {
    let ctx = context(config).map_err(err)?;
    let request = request.to_string();
    let answer = py.detach(move || colmin_service::negotiate(&request, &ctx));
    match answer {
        Ok(a) => serde_json::to_string(&a).map_err(|e| err(format!("answer: {e}"))),
        Err(e) => {
            let exc = RequestError::new_err(format!("{}: {}", e.field, e.message));
            exc.value(py).setattr("field", e.field)?;
            exc.value(py).setattr("reason", e.message)?;
            Err(exc)
        }
    }
}
