//! Log set-up for the binary: pretty or JSON lines, filtered by an `EnvFilter` directive.

use tracing_subscriber::EnvFilter;

use crate::config::LogFormat;
use crate::error::ServerError;

/// Install the global tracing subscriber. Each plan request is one `plan` span carrying
/// `model`, `request_id`, `queue_us`, `batch_size`, `inference_us`, `total_us` and `code`.
pub fn init(format: LogFormat, filter: &str) -> Result<(), ServerError> {
    let filter = EnvFilter::try_new(filter)
        .map_err(|e| ServerError::Config(format!("log filter `{filter}`: {e}")))?;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE);
    let result = match format {
        LogFormat::Pretty => builder.try_init(),
        LogFormat::Json => builder.json().with_current_span(true).try_init(),
    };
    result.map_err(|e| ServerError::Config(format!("cannot install logger: {e}")))
}
