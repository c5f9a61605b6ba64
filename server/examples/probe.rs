//! A tiny stand-in for grpcurl (which cannot be installed on this machine): lists services via
//! server reflection, describes one, checks health, lists models and makes one Plan call.
//!
//! ```text
//! cargo run -p offdyn-server --example probe -- http://127.0.0.1:50051 list
//! cargo run -p offdyn-server --example probe -- http://127.0.0.1:50051 describe offdyn.planner.v1.Planner
//! cargo run -p offdyn-server --example probe -- http://127.0.0.1:50051 health [SERVICE]
//! cargo run -p offdyn-server --example probe -- http://127.0.0.1:50051 models
//! cargo run -p offdyn-server --example probe -- http://127.0.0.1:50051 plan MODEL SEED
//! ```
//! Set `OFFDYN_AUTH_TOKEN` to send `authorization: Bearer <token>`.

use anyhow::{Context, bail};
use offdyn_proto::planner::v1 as pb;
use prost::Message;
use tonic::Request;
use tonic_reflection::pb::v1::{
    ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
    server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
};

fn authed<T>(msg: T) -> anyhow::Result<Request<T>> {
    let mut r = Request::new(msg);
    if let Ok(token) = std::env::var("OFFDYN_AUTH_TOKEN") {
        r.metadata_mut()
            .insert("authorization", format!("Bearer {token}").parse()?);
    }
    Ok(r)
}

async fn reflect(url: &str, req: MessageRequest) -> anyhow::Result<MessageResponse> {
    let channel = tonic::transport::Channel::from_shared(url.to_string())?
        .connect()
        .await?;
    let mut client = ServerReflectionClient::new(channel);
    let msg = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(req),
    };
    let mut stream = client
        .server_reflection_info(authed(tokio_stream::iter([msg]))?)
        .await?
        .into_inner();
    let resp = stream.message().await?.context("no reflection response")?;
    resp.message_response.context("empty reflection response")
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (url, cmd) = match args.as_slice() {
        [url, cmd, ..] => (url.clone(), cmd.as_str()),
        _ => bail!("usage: probe URL list|describe SYMBOL|health [SERVICE]|models|plan MODEL SEED"),
    };
    match cmd {
        "list" => {
            let MessageResponse::ListServicesResponse(list) =
                reflect(&url, MessageRequest::ListServices(String::new())).await?
            else {
                bail!("unexpected reflection response");
            };
            for s in list.service {
                println!("{}", s.name);
            }
        }
        "describe" => {
            let symbol = args.get(2).context("describe needs a symbol")?;
            let MessageResponse::FileDescriptorResponse(files) =
                reflect(&url, MessageRequest::FileContainingSymbol(symbol.clone())).await?
            else {
                bail!("unexpected reflection response");
            };
            for bytes in files.file_descriptor_proto {
                let file = prost_types::FileDescriptorProto::decode(bytes.as_slice())?;
                let package = file.package();
                for svc in &file.service {
                    println!("{package}.{} is a service:", svc.name());
                    for m in &svc.method {
                        let stream = |s: bool| if s { "stream " } else { "" };
                        println!(
                            "  rpc {}( {}{} ) returns ( {}{} );",
                            m.name(),
                            stream(m.client_streaming()),
                            m.input_type(),
                            stream(m.server_streaming()),
                            m.output_type()
                        );
                    }
                }
            }
        }
        "health" => {
            let service = args.get(2).cloned().unwrap_or_default();
            let channel = tonic::transport::Channel::from_shared(url.clone())?
                .connect()
                .await?;
            let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
            let resp = client
                .check(tonic_health::pb::HealthCheckRequest { service })
                .await?
                .into_inner();
            println!("{:?}", resp.status());
        }
        "models" => {
            let mut client = pb::planner_client::PlannerClient::connect(url.clone()).await?;
            let models = client
                .list_models(authed(pb::ListModelsRequest {})?)
                .await?;
            println!("{:#?}", models.into_inner());
        }
        "plan" => {
            let model = args.get(2).context("plan needs MODEL")?.clone();
            let seed: u64 = args.get(3).map_or(Ok(0), |s| s.parse())?;
            let mut client = pb::planner_client::PlannerClient::connect(url.clone()).await?;
            let info = client
                .get_model(authed(pb::GetModelRequest {
                    name: model.clone(),
                })?)
                .await?
                .into_inner();
            let req = pb::PlanRequest {
                model,
                state: vec![0.0; info.obs_dim as usize],
                context: Some(pb::Context {
                    r#return: 1.0,
                    dynamics_score: 1.0,
                    inverse_context: 0.0,
                }),
                overrides: Some(pb::Overrides {
                    seed: Some(seed),
                    ..Default::default()
                }),
                request_id: "probe".into(),
            };
            let resp = client.plan(authed(req)?).await?.into_inner();
            println!(
                "action {:?}\nhorizon {} obs_dim {} act_dim {} kind {:?} batch_size {}\ntimings {:?}\nfirst planned state {:?}",
                resp.action,
                resp.horizon,
                resp.obs_dim,
                resp.act_dim,
                resp.kind(),
                resp.batch_size,
                resp.timings.unwrap_or_default(),
                &resp.planned_states[..resp.obs_dim as usize]
            );
        }
        other => bail!("unknown command `{other}`"),
    }
    Ok(())
}
