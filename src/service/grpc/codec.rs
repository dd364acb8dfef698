//! The generated services' codec: prost's, except that a request that does
//! not decode is the client's fault (INVALID_ARGUMENT naming the message),
//! and is logged and counted as a refused call, since no handler sees it.
//! [`Framed`] checks the gRPC framing of a request body before tonic reads
//! it, which would answer a bad frame INTERNAL and log nothing.

use std::any::type_name;
use std::future::Future;
use std::marker::PhantomData;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Instant;

use bytes::Bytes;
use http_body::{Body, Frame, SizeHint};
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

/// Logs and counts `status`, a refusal of the request being read, against
/// the call served (not in a session's own task, which logs its end itself).
fn refuse(status: &Status) {
    let _ = CALL.try_with(|call| call_log::refused(&call.path, status, call.started));
}

/// What one API call's request body may hold.
#[derive(Clone, Copy, Debug)]
pub struct Framing {
    /// The method takes exactly one message (it does not stream requests).
    pub single: bool,
    /// `--max-message-size`, in bytes.
    pub max_message: usize,
}

/// A request body whose gRPC frames are checked as they pass: no
/// compressed flag (the server accepts no compression), no message over
/// the size limit, no frame cut short, one message for a method that takes
/// one. A violation ends the body with a status tonic hands on as it is.
pub struct Framed<B> {
    inner: B,
    /// None: an open service, passed through unchecked.
    framing: Option<Framing>,
    header: [u8; 5],
    header_len: usize,
    /// Payload bytes of the current frame still to come.
    payload_left: usize,
    messages: usize,
    done: bool,
}

impl<B> Framed<B> {
    pub fn new(inner: B, framing: Option<Framing>) -> Self {
        Framed {
            inner,
            framing,
            header: [0; 5],
            header_len: 0,
            payload_left: 0,
            messages: 0,
            done: false,
        }
    }

    /// Follows the frames through `data`.
    fn check(&mut self, framing: Framing, mut data: &[u8]) -> Result<(), Status> {
        while !data.is_empty() {
            if self.payload_left > 0 {
                let n = self.payload_left.min(data.len());
                self.payload_left -= n;
                data = &data[n..];
                continue;
            }
            let n = (self.header.len() - self.header_len).min(data.len());
            self.header[self.header_len..self.header_len + n].copy_from_slice(&data[..n]);
            self.header_len += n;
            data = &data[n..];
            if self.header_len < self.header.len() {
                break;
            }
            self.header_len = 0;
            self.messages += 1;
            if self.header[0] != 0 {
                return Err(Status::invalid_argument(format!(
                    "message {}: compressed flag {} set, but the server accepts no compression",
                    self.messages, self.header[0]
                )));
            }
            let len = u32::from_be_bytes([
                self.header[1],
                self.header[2],
                self.header[3],
                self.header[4],
            ]);
            // A u32 always fits the usize of the platforms served.
            self.payload_left = len as usize;
            if self.payload_left > framing.max_message {
                return Err(Status::out_of_range(format!(
                    "message {} has {len} bytes, over --max-message-size ({} bytes)",
                    self.messages, framing.max_message
                )));
            }
            if framing.single && self.messages > 1 {
                return Err(Status::invalid_argument(
                    "the method takes one request message, more came",
                ));
            }
        }
        Ok(())
    }

    /// What is wrong with the body when it ends here.
    fn check_end(&self, framing: Framing) -> Result<(), Status> {
        if self.header_len > 0 || self.payload_left > 0 {
            return Err(Status::invalid_argument(format!(
                "message {} is cut short: the body ended inside its frame",
                self.messages.max(1)
            )));
        }
        if framing.single && self.messages == 0 {
            return Err(Status::invalid_argument("the request holds no message"));
        }
        Ok(())
    }
}

impl<B> Body for Framed<B>
where
    B: Body<Data = Bytes> + Unpin,
    B::Error: Into<tonic::codegen::StdError>,
{
    type Data = Bytes;
    type Error = tonic::codegen::StdError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = self.get_mut();
        if this.done {
            return Poll::Ready(None);
        }
        let polled = match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Pending => return Poll::Pending,
            Poll::Ready(polled) => polled,
        };
        let Some(framing) = this.framing else {
            return Poll::Ready(polled.map(|frame| frame.map_err(Into::into)));
        };
        let checked = match &polled {
            Some(Ok(frame)) => match frame.data_ref() {
                Some(data) => this.check(framing, data),
                None => Ok(()),
            },
            Some(Err(_)) => Ok(()),
            None => {
                this.done = true;
                this.check_end(framing)
            }
        };
        match checked {
            Ok(()) => Poll::Ready(polled.map(|frame| frame.map_err(Into::into))),
            Err(status) => {
                this.done = true;
                refuse(&status);
                Poll::Ready(Some(Err(Box::new(status))))
            }
        }
    }

    /// A checked body says it ended only once its end was checked.
    fn is_end_stream(&self) -> bool {
        self.done || (self.framing.is_none() && self.inner.is_end_stream())
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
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
            refuse(&status);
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
