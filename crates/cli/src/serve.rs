//! `colmin serve` (the negotiation as an HTTP service, [`colmin_service::http`]) and `colmin
//! negotiate FILE` (the same negotiation of one request, in this process, printed as the
//! service would answer it).

use super::{configure, load_config, ModelArgs, NegotiationArgs};
use anyhow::{bail, Context, Result};
use colmin_service::http::{Server, ServerConfig};
use colmin_service::{Limits, ServiceContext};
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// The arguments of `colmin serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0: a free one; the URL printed names it). Anything other
    /// than loopback exposes the service to the network: it has no authentication.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: String,
    /// Negotiation worker threads (default: the machine's cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Requests waiting for a worker at most; beyond, 503 with Retry-After.
    #[arg(long, default_value_t = 64)]
    queue: usize,
    /// Open connections at most; beyond, 503.
    #[arg(long, default_value_t = 256)]
    max_connections: usize,
    /// Seconds for a whole request to arrive once it has begun (408 beyond).
    #[arg(long, default_value_t = 10.0)]
    read_timeout_s: f64,
    /// Seconds a kept-alive connection may stay idle.
    #[arg(long, default_value_t = 5.0)]
    keep_alive_s: f64,
    #[command(flatten)]
    context: ContextArgs,
}

/// What `colmin serve` and `colmin negotiate` serve requests with: the operator's side.
#[derive(clap::Args)]
pub struct ContextArgs {
    /// The longest time budget a request may ask for, and the budget of one that asks for
    /// none, seconds.
    #[arg(long, default_value_t = 10.0)]
    budget_s: f64,
    /// Configuration file (TOML): the driving stack, the negotiation's defaults and the model
    /// of each role (`[models]`), which a request's `server` names.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    negotiation: NegotiationArgs,
    #[command(flatten)]
    models: ModelArgs,
}

/// The arguments of `colmin negotiate`.
#[derive(clap::Args)]
pub struct NegotiateArgs {
    /// The request (JSON, as `POST /v1/negotiate` takes it; docs/serve.md); - for stdin.
    file: PathBuf,
    /// Indent the answer.
    #[arg(long)]
    pretty: bool,
    #[command(flatten)]
    context: ContextArgs,
}

fn seconds(name: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
        bail!("--{name} {s}: must be more than 0 and at most 3600 seconds");
    }
    Ok(Duration::from_secs_f64(s))
}

fn context(a: &ContextArgs) -> Result<ServiceContext> {
    seconds("budget-s", a.budget_s)?;
    let (config, backends) = configure(load_config(a.config.as_deref())?, None, &a.negotiation, &a.models)?;
    Ok(ServiceContext::new(config, backends).with_limits(Limits { max_budget_s: a.budget_s, ..Limits::default() }))
}

/// Runs `colmin serve` until the process is stopped.
pub fn serve(args: ServeArgs) -> Result<()> {
    // A client that goes away is the connection's business, never the process's end (`main`
    // restores SIGPIPE's default for the printing commands).
    #[cfg(unix)]
    // SAFETY: setting a signal disposition before any thread of this command exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_IGN);
    }
    let ctx = context(&args.context)?;
    let config = ServerConfig {
        workers: args.workers.unwrap_or_else(|| ServerConfig::default().workers),
        queue: args.queue,
        max_connections: args.max_connections,
        read_timeout: seconds("read-timeout-s", args.read_timeout_s)?,
        keep_alive: seconds("keep-alive-s", args.keep_alive_s)?,
        ..ServerConfig::default()
    };
    let (workers, queue) = (config.workers, config.queue);
    let models: Vec<String> = ctx.model_names().into_iter().map(|(r, m)| format!("{r} {m}")).collect();
    let server = Server::bind(args.addr.as_str(), Arc::new(ctx), config)
        .with_context(|| format!("cannot listen on {}", args.addr))?;
    let addr = server.local_addr()?;
    eprintln!(
        "colmin serve: {workers} workers, queue {queue}; POST /v1/negotiate, GET /health, GET /openapi.json; models: {}",
        models.join(", ")
    );
    println!("http://{addr}");
    std::io::stdout().flush()?;
    server.run();
    Ok(())
}

/// Runs `colmin negotiate FILE`: prints the answer the service would give (the same JSON).
pub fn negotiate(args: NegotiateArgs) -> Result<()> {
    let ctx = context(&args.context)?;
    let text = if args.file.as_os_str() == "-" {
        let mut s = String::new();
        std::io::stdin().take(4 * 1024 * 1024 + 1).read_to_string(&mut s).context("reading the request from stdin")?;
        s
    } else {
        let meta = std::fs::metadata(&args.file).with_context(|| format!("cannot read {}", args.file.display()))?;
        if meta.len() > 4 * 1024 * 1024 {
            bail!("{}: {} bytes: a request is at most 4 MiB", args.file.display(), meta.len());
        }
        std::fs::read_to_string(&args.file).with_context(|| format!("cannot read {}", args.file.display()))?
    };
    let answer = colmin_service::negotiate(&text, &ctx).map_err(|e| anyhow::anyhow!("request refused: {e}"))?;
    let out = if args.pretty { serde_json::to_string_pretty(&answer)? } else { serde_json::to_string(&answer)? };
    println!("{out}");
    Ok(())
}
