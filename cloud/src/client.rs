//! The motion library's remote API, as a program away from the cloud uses it: send
//! demonstrations, export them, list library versions and roll back to one.
//!
//! Each call retries while the session is still finding the cloud (a command-line tool that
//! has just opened its session has no route yet) and gives up after [`LibraryClient::REACH`].

use std::time::{Duration, Instant};

use atmas_proto::bus;
use atmas_proto::keys::{Keys, Service};
use atmas_proto::msg::{
    DemoReceipt, DemoSet, Demonstration, ExportRequest, LibraryVersions, VersionsRequest,
};
use atmas_proto::wire::Message;
use zenoh::Session;

use crate::Error;

/// One task's motion library on a running cloud.
#[derive(Debug)]
pub struct LibraryClient<'a> {
    session: &'a Session,
    keys: Keys,
    task: String,
    sender: String,
}

impl<'a> LibraryClient<'a> {
    /// How long a call keeps trying to reach the cloud.
    pub const REACH: Duration = Duration::from_secs(10);
    /// How long one try waits for the reply.
    const TRY: Duration = Duration::from_secs(2);

    /// The library of `task` at the site `keys` name, over `session`, sending
    /// demonstrations as `sender`: the quota they count against, and in a deployment the
    /// name the session's certificate may send as.
    pub fn new(session: &'a Session, keys: Keys, task: &str, sender: &str) -> Self {
        Self {
            session,
            keys,
            task: task.to_owned(),
            sender: sender.to_owned(),
        }
    }

    /// Stores `demo`; the receipt says under which id and how many the goal now has.
    pub async fn store(&self, demo: &Demonstration) -> Result<DemoReceipt, Error> {
        let key = self.keys.demos_service(&self.task, &self.sender);
        self.ask(&key, demo).await
    }

    /// Every stored demonstration.
    pub async fn export(&self) -> Result<DemoSet, Error> {
        self.ask(&self.keys.export_service(&self.task), &ExportRequest {})
            .await
    }

    /// The library's versions, after making `rollback` current when it is given.
    pub async fn versions(&self, rollback: Option<u64>) -> Result<LibraryVersions, Error> {
        self.ask(
            &self.keys.versions_service(&self.task),
            &VersionsRequest { rollback },
        )
        .await
    }

    async fn ask<Req: Message, Rep: Message>(
        &self,
        key: &Service<Req, Rep>,
        req: &Req,
    ) -> Result<Rep, Error> {
        let deadline = Instant::now() + Self::REACH;
        loop {
            match bus::query(self.session, key, req, Self::TRY).await {
                Err(atmas_proto::Error::NoReply { .. }) if Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(atmas_proto::Error::NoReply { .. }) => {
                    return Err(Error::Unreachable {
                        key: key.to_string(),
                        within: Self::REACH,
                    });
                }
                other => return Ok(other?),
            }
        }
    }
}
