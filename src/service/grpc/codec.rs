//! The generated services' codec: prost's, except that a request that does
//! not decode is the client's fault (INVALID_ARGUMENT naming the message),
//! and is logged and counted as a refused call, since no handler sees it.

use std::any::type_name;
use std::future::Future;
use std::marker::PhantomData;
use std::time::Instant;

use prost::Message;
use tonic::Status;
use tonic::codec::{Codec, DecodeBuf, Decoder};
use tonic_prost::ProstCodec;

use super::call_log;

/// The call whose request is being decoded, as the access layer saw it.
struct Call {
    path: String,
    started: Instant,
}

tokio::task_local! {
    static CALL: Call;
}

/// Runs `future` (a call to `path` being served) so that a request message
/// of it that fails to decode is logged against the call.
pub fn serve<F: Future>(
    path: String,
    started: Instant,
    future: F,
) -> impl Future<Output = F::Output> {
    CALL.scope(Call { path, started }, future)
}

/// [`ProstCodec`] with [`ProtoDecoder`].
#[derive(Debug, Clone)]
pub struct ProtoCodec<T, U> {
    inner: ProstCodec<T, U>,
}

impl<T, U> Default for ProtoCodec<T, U> {
    fn default() -> Self {
        ProtoCodec {
            inner: ProstCodec::default(),
        }
    }
}

impl<T, U> Codec for ProtoCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = <ProstCodec<T, U> as Codec>::Encoder;
    type Decoder = ProtoDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        self.inner.encoder()
    }

    fn decoder(&mut self) -> Self::Decoder {
        ProtoDecoder(PhantomData)
    }
}

/// Decodes `U` with prost; a failure is INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct ProtoDecoder<U>(PhantomData<U>);

impl<U: Message + Default> Decoder for ProtoDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(src).map(Some).map_err(|error| {
            let status =
                Status::invalid_argument(format!("cannot decode {}: {error}", message_name::<U>()));
            // Within a served call (not in a session's own task, which logs
            // its end itself): log and count the refusal.
            let _ = CALL.try_with(|call| call_log::refused(&call.path, &status, call.started));
            status
        })
    }
}

/// The protobuf name of a generated `actionpriors.v1` message.
fn message_name<U>() -> String {
    let rust = type_name::<U>();
    format!(
        "actionpriors.v1.{}",
        rust.rsplit("::").next().unwrap_or(rust)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::grpc::proto::SubmitPolicyRequest;

    #[test]
    fn a_message_is_named_as_its_proto_names_it() {
        assert_eq!(
            message_name::<SubmitPolicyRequest>(),
            "actionpriors.v1.SubmitPolicyRequest"
        );
    }
}
