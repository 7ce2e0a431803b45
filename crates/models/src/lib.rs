//! # colmin-models
//!
//! Model construction for a run: the layer between the configuration and the negotiation.
//! The negotiation ([`colmin_negotiate`]) knows a [`colmin_llm::ChatModel`] per role and
//! nothing of servers, files or inference engines; this crate turns the configuration's
//! `[models]` section into those models:
//! - [`config`] holds [`ModelSpec`] (the embedded model, an OpenAI-compatible server, a GGUF file)
//!   and [`ModelsConfig`], one per role, with their checks;
//! - [`build`](mod@build) holds [`ModelsConfig::build`], which builds each distinct model once (one
//!   client per server, one loaded copy per GGUF file) into the run's
//!   [`Backends`](colmin_negotiate::Backends), recording or replaying answers as
//!   [`Recording`] says;
//! - [`cache`] holds [`CachedModel`], which records a model's answers to files keyed by
//!   [`request_key`] and replays them with no model behind it (reproducible runs without a
//!   server).
//!
//! ```
//! use colmin_llm::ChatModel;
//! use colmin_models::{ModelSpec, ModelsConfig, Recording};
//!
//! let models: ModelsConfig = toml::from_str("deep_reflection = \"embedded\"").unwrap();
//! assert_eq!(models, ModelsConfig::all(ModelSpec::Named("embedded".into())));
//! let backends = models.build(&Default::default(), &Recording::None)?;
//! assert_eq!(backends.models.deep.name(), "embedded-rules");
//! # Ok::<(), String>(())
//! ```

#![warn(missing_docs)]

pub mod build;
pub mod cache;
pub mod config;

pub use build::Recording;
pub use cache::{request_key, CacheEntry, CacheMode, CachedModel, RecordedRequest};
pub use config::{ModelSpec, ModelsConfig};
