//! m2dm studio: `m2dm serve`'s HTTP server and web page, over the pipeline library, generic over a burn
//! [`Backend`](burn::tensor::backend::Backend).
//!
//! - [`api`]: the JSON requests and their checks ([`Limits`], [`ModelInfo`]);
//! - [`engine`]: the model's thread, its bounded queue and the batching of concurrent requests;
//! - [`store`]: the motions on disk, by random id, bounded in count;
//! - [`server`]: the axum router, its handlers and a clean stop;
//! - [`page`]: the page's files, embedded.
//!
//! The model runs on one thread that the caller gives it ([`Worker::run`]), so a CPU backend can run it inside
//! its compute pool; the HTTP side runs on tokio.
//!
//! ```no_run
//! use std::sync::Arc;
//!
//! use burn::backend::NdArray;
//! use m2dm_pipeline::{Generator, bundle};
//! use m2dm_studio::{EngineConfig, Limits, ModelInfo, Store, Studio};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = bundle::model_dir(None)?;
//! let generator = Generator::<NdArray>::load(&dir, &Default::default())?;
//! let store = Arc::new(Store::open(std::path::Path::new("studio-motions"), 200, false)?);
//! let (engine, worker) = m2dm_studio::engine::channel(EngineConfig::default());
//! let info = ModelInfo::of(&generator, "default", 25);
//! let limits = Limits::default();
//! let studio = Arc::new(Studio { engine, store: Arc::clone(&store), info, limits, queue: 64, token: None });
//! let runtime = tokio::runtime::Runtime::new()?;
//! let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:8080"))?;
//! let shutdown = {
//!     let _entered = runtime.enter();
//!     m2dm_studio::server::shutdown_signal()?
//! };
//! let server = std::thread::spawn(move || runtime.block_on(m2dm_studio::serve(listener, studio, shutdown)));
//! worker.run(&generator, &store); // until the server stops
//! server.join().expect("the server thread")?;
//! # Ok(())
//! # }
//! ```

pub mod api;
pub mod engine;
pub mod error;
pub mod page;
pub mod server;
pub mod store;

pub use api::{Limits, ModelInfo};
pub use engine::{Engine, EngineConfig, Worker};
pub use error::ApiError;
pub use server::{Studio, router, serve};
pub use store::{MotionId, Store};
