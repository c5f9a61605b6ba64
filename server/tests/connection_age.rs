//! Max connection age: the server closes (GOAWAY) a client connection once it is older than
//! the limit, the client reconnects on its own (so it would re-resolve DNS), and a stream open
//! across the limit still finishes. Connections are counted by a loopback TCP relay between
//! client and server.

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use common::*;
use offdyn_proto::planner::v1 as pb;
use offdyn_server::RunningServer;
use tokio::net::{TcpListener, TcpStream};

/// Relay every connection to `127.0.0.1:port` on to `to`; returns the relay address and the
/// number of connections accepted so far.
async fn counting_relay(to: SocketAddr) -> (SocketAddr, Arc<AtomicUsize>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind relay");
    let addr = listener.local_addr().expect("relay addr");
    let count = Arc::new(AtomicUsize::new(0));
    let c = Arc::clone(&count);
    tokio::spawn(async move {
        while let Ok((mut inbound, _)) = listener.accept().await {
            c.fetch_add(1, Ordering::SeqCst);
            tokio::spawn(async move {
                if let Ok(mut outbound) = TcpStream::connect(to).await {
                    let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                }
            });
        }
    });
    (addr, count)
}

#[tokio::test]
async fn old_connections_are_closed_and_the_client_reconnects() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.max_connection_age = Some(Duration::from_millis(700));
    cfg.metrics_listen = None;
    let server = RunningServer::start(cfg).await.expect("server starts");
    let (relay, connections) = counting_relay(server.grpc_addr()).await;
    let mut client = client(relay).await;

    client.plan(request(1)).await.expect("first plan");
    assert_eq!(connections.load(Ordering::SeqCst), 1);

    // A stream opened before the age limit, used across it.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(request(2)).await.expect("send");
    let mut stream = client
        .plan_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect("open stream")
        .into_inner();
    let first = stream.message().await.expect("stream").expect("one answer");
    assert!(matches!(
        first.outcome,
        Some(pb::plan_stream_response::Outcome::Plan(_))
    ));

    tokio::time::sleep(Duration::from_millis(1500)).await;
    // The old connection got GOAWAY; the stream open on it still answers.
    tx.send(request(3)).await.expect("send");
    let late = stream.message().await.expect("stream").expect("answer");
    assert!(
        matches!(
            late.outcome,
            Some(pb::plan_stream_response::Outcome::Plan(_))
        ),
        "stream open across the age limit broke: {late:?}"
    );
    drop(tx);

    // New calls go over a new connection, opened by the client itself.
    let mut ok = false;
    for _ in 0..20 {
        if client.plan(request(4)).await.is_ok() && connections.load(Ordering::SeqCst) >= 2 {
            ok = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        ok,
        "after the age limit no new connection was made ({} so far)",
        connections.load(Ordering::SeqCst)
    );
    server.shutdown().await.expect("clean shutdown");
}
