//! `m2dm serve`: m2dm studio, a web page and a JSON API over a loaded model ([`m2dm_studio`] has the server).
//!
//! The model samples on this thread (the compute pool's), the HTTP side on a tokio runtime of its own threads.
//! SIGINT or SIGTERM stop accepting, finish the requests in flight, and exit 0.

use std::io::Write;
use std::net::ToSocketAddrs;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_pipeline::Generator;
use m2dm_pipeline::bundle::model_dir;
use m2dm_studio::{EngineConfig, Limits, ModelInfo, Store, Studio};

use crate::backend::{self, Backend};

/// Arguments of `m2dm serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The diffusion run to serve. Default: $M2DM_MODEL, else the shipped model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Address to listen on. Anything but loopback lets other machines in: give --token too.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port (0: any free port; the URL printed says which).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Where generated motions are kept. Default: a new folder in the system's temporary directory, removed when
    /// the server stops. A folder given here is kept, and a later server takes up its motions.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Most motions kept; beyond it the oldest is removed.
    #[arg(long, default_value_t = 200)]
    pub max_motions: usize,
    /// Requests that may wait for the model; one more gets 503 with Retry-After.
    #[arg(long, default_value_t = 64)]
    pub queue: usize,
    /// Most concurrent generate requests sampled as one batch (1: one at a time).
    #[arg(long, default_value_t = 16)]
    pub max_batch: usize,
    /// Reverse diffusion steps of a request that names none.
    #[arg(long, default_value_t = 25)]
    pub steps: usize,
    /// Require this token on every API request (`Authorization: Bearer TOKEN`; the page takes it from
    /// /#token=TOKEN). Default: $M2DM_TOKEN, else none.
    #[arg(long, env = "M2DM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

/// Run `m2dm serve`.
pub fn run(args: ServeArgs) -> anyhow::Result<ExitCode> {
    if args.queue == 0 || args.max_batch == 0 || args.max_motions == 0 {
        bail!("--queue, --max-batch and --max-motions must be at least 1");
    }
    let addr = (args.host.as_str(), args.port)
        .to_socket_addrs()
        .with_context(|| format!("--host {}: not an address to listen on", args.host))?
        .next()
        .with_context(|| format!("--host {}: no address", args.host))?;
    let dir = model_dir(args.model.as_deref())?;
    let generator = Generator::<Backend>::load(&dir, &backend::device())?;
    if !(1..=generator.diffusion_steps()).contains(&args.steps) {
        bail!("--steps {}: the model has {} diffusion steps", args.steps, generator.diffusion_steps());
    }
    let name = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
    let info = ModelInfo::of(&generator, &name, args.steps);
    let (root, temporary) = match &args.store {
        Some(root) => (root.clone(), false),
        None => (std::env::temp_dir().join(format!("m2dm-studio-{}", std::process::id())), true),
    };
    let store = Arc::new(Store::open(&root, args.max_motions, temporary)?);
    let (engine, worker) = m2dm_studio::engine::channel(EngineConfig { queue: args.queue, max_batch: args.max_batch });
    if args.token.as_deref().is_some_and(str::is_empty) {
        bail!("--token is empty");
    }
    let (queue, token) = (args.queue, args.token.clone());
    let studio = Arc::new(Studio { engine, store: Arc::clone(&store), info, limits: Limits::default(), queue, token });
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("m2dm-http")
        .enable_all()
        .build()
        .context("cannot start the HTTP threads")?;
    let listener =
        runtime.block_on(tokio::net::TcpListener::bind(addr)).with_context(|| format!("cannot listen on {addr}"))?;
    let shutdown = {
        let _entered = runtime.enter();
        m2dm_studio::server::shutdown_signal().context("cannot install the SIGINT/SIGTERM handlers")?
    };
    let bound = listener.local_addr().context("the listening address")?;
    if !bound.ip().is_loopback() && args.token.is_none() {
        eprintln!(
            "warning: listening on {bound}, which other machines can reach, with no authentication: anyone who can \
             connect can generate motion and download what is stored (--token TOKEN requires a token)"
        );
    }
    if args.token.is_some() {
        eprintln!("every API request needs the token; open the page as http://{bound}/#token=TOKEN");
    }
    eprintln!("model {} ({} backend); motions in {}", dir.display(), backend::NAME, store.root().display());
    println!("m2dm studio: http://{bound}/");
    std::io::stdout().flush().context("stdout")?;
    let server = std::thread::Builder::new()
        .name("m2dm-http-main".into())
        .spawn(move || runtime.block_on(m2dm_studio::serve(listener, studio, shutdown)))
        .context("cannot start the server thread")?;
    // Returns when the server has stopped and dropped its handle of the queue.
    worker.run(&generator, &store);
    let served = server.join().map_err(|_| anyhow::anyhow!("the server thread panicked"))?;
    served.context("the server failed")?;
    eprintln!("m2dm serve: stopped cleanly");
    Ok(ExitCode::SUCCESS)
}
