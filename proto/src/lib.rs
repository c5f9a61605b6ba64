//! The `offdyn.planner.v1` gRPC API: the prost messages and tonic client/server generated from
//! `offdyn/planner/v1/planner.proto`, and the encoded file descriptor set for server reflection.
//!
//! This crate owns the wire format only. prost types must not travel past the gRPC layers of
//! `offdyn-server` and `offdyn-client`; both convert to domain types at their edges.
#![deny(missing_docs)]

use tonic::Code;

/// Version 1 of the planner API (`offdyn.planner.v1`).
pub mod planner {
    /// Generated code for package `offdyn.planner.v1`.
    pub mod v1 {
        #![allow(missing_docs, clippy::all)]
        tonic::include_proto!("offdyn.planner.v1");
    }
}

/// Encoded `google.protobuf.FileDescriptorSet` of `planner.proto` (with source info), for
/// `tonic_reflection::server::Builder::register_encoded_file_descriptor_set`.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/planner_descriptor.bin"));

/// Fully qualified name of the planner service, as used by gRPC health and reflection.
pub const PLANNER_SERVICE_NAME: &str = "offdyn.planner.v1.Planner";

/// The canonical upper-case name of a gRPC status code (`NOT_FOUND`), as in error messages
/// and metric labels of the server and the client.
pub fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::planner::v1::*;
    use prost::Message;

    #[test]
    fn descriptor_set_names_the_service() {
        let text = String::from_utf8_lossy(super::FILE_DESCRIPTOR_SET);
        assert!(text.contains("offdyn.planner.v1") || text.contains("offdyn/planner/v1"));
        assert!(text.contains("PlanStream"));
    }

    #[test]
    fn plan_request_round_trips() {
        let req = PlanRequest {
            model: "hopper".into(),
            state: vec![0.5, -1.0],
            context: Some(Context {
                r#return: 1.0,
                dynamics_score: 1.0,
                inverse_context: 0.0,
            }),
            overrides: Some(Overrides {
                seed: Some(7),
                ..Default::default()
            }),
            request_id: "a".into(),
        };
        let back = PlanRequest::decode(req.encode_to_vec().as_slice()).expect("decodes");
        assert_eq!(back, req);
    }
}
