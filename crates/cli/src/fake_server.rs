//! `colmin fake-server`: the command-line wrapper of [`colmin_fake_server`] (an
//! OpenAI-compatible chat-completions server on loopback that answers every role competently
//! and fails a chosen fraction of the calls): its arguments, the signals and stdin that stop it,
//! the URL it prints and the summary it leaves.

use anyhow::{bail, Context, Result};
use colmin_fake_server::{summary_text, Chaos, Fault};
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The arguments of `colmin fake-server`.
#[derive(clap::Args, Clone, Debug)]
pub struct FakeServerArgs {
    /// Loopback port to listen on (0: a free one; the URL printed names it).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// The model id served (`/v1/models` lists it; a request for another model gets a 404).
    #[arg(long, default_value = "fake-model")]
    pub model: String,
    /// Fraction of chat calls answered with a fault, 0 to 1.
    #[arg(long, default_value_t = 0.0)]
    pub fail_rate: f64,
    /// Seed of the fault draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Append a JSON line per injected fault to this file, and a summary line when stopping.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Inject only these fault kinds (comma list; default: every kind).
    #[arg(long, value_delimiter = ',')]
    pub faults: Vec<String>,
    /// Serve until SIGINT or SIGTERM only; by default the server also stops when its stdin
    /// closes (a background job of a script has /dev/null as stdin: use this flag there).
    #[arg(long)]
    pub ignore_stdin: bool,
    /// Draw by the number of times a body was seen even when the client's `x-colmin-retry`
    /// header says which attempt it is (a diagnostic: with episodes in parallel, identical
    /// bodies then race for the draws and repeated runs differ).
    #[arg(long)]
    pub ignore_retry_header: bool,
}

static STOP: AtomicBool = AtomicBool::new(false);

#[cfg(unix)]
extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Runs `colmin fake-server` until SIGINT/SIGTERM or, unless `--ignore-stdin`, until stdin
/// closes; then prints the summary on stderr (and into the log).
pub fn run(args: FakeServerArgs) -> Result<()> {
    if !(args.fail_rate.is_finite() && (0.0..=1.0).contains(&args.fail_rate)) {
        bail!("--fail-rate {}: must be between 0 and 1", args.fail_rate);
    }
    if args.model.trim().is_empty() {
        bail!("--model must not be empty");
    }
    let kinds = Fault::parse_list(&args.faults).map_err(|e| anyhow::anyhow!("--faults {e}"))?;
    let log = match &args.log {
        Some(path) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("cannot open the log {}", path.display()))?,
        ),
        None => None,
    };
    #[cfg(unix)]
    // SAFETY: installing signal dispositions before the server's threads start; the handler
    // only stores to an atomic, which is async-signal-safe.
    unsafe {
        // A client that hangs up mid-answer must not kill the server.
        libc::signal(libc::SIGPIPE, libc::SIG_IGN);
        libc::signal(libc::SIGINT, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
    let mut chaos = Chaos::new(&args.model, args.seed, args.fail_rate, kinds, log);
    chaos.ignore_retry_header = args.ignore_retry_header;
    let chaos = Arc::new(chaos);
    let mut server = chaos.serve(args.port).with_context(|| format!("cannot listen on 127.0.0.1:{}", args.port))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", server.url()).and_then(|_| out.flush()).context("writing the URL on stdout")?;
    }
    eprintln!(
        "fake-server: serving `{}` at {}, fail rate {}, seed {}{}",
        args.model,
        server.url(),
        args.fail_rate,
        args.seed,
        if args.ignore_stdin { "; stop with SIGTERM" } else { "; stops when stdin closes" }
    );
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    if !args.ignore_stdin {
        let tx = tx.clone();
        std::thread::Builder::new()
            .name("fake-server-stdin".into())
            .spawn(move || {
                let mut sink = [0u8; 256];
                let mut stdin = std::io::stdin().lock();
                while matches!(stdin.read(&mut sink), Ok(n) if n > 0) {}
                let _ = tx.send(());
            })
            .context("starting the stdin thread")?;
    }
    while !STOP.load(Ordering::SeqCst) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(()) => break,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    drop(tx);
    server.stop();
    let summary = chaos.summary();
    chaos.finish_log(&summary);
    eprintln!("{}", summary_text(&summary));
    Ok(())
}
