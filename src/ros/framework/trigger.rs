//! A `std_srvs/Trigger` service that tells a node's loop to act (the robot policy's
//! `~/reset`), answered at once with what the loop will do.

use std::pin::pin;

use futures::StreamExt;
use ros2_client::service::Server;
use ros2_client::{Name, Node, ServiceMapping, ServiceTypeName};

use crate::error::{Debugged, Error, Result};
use crate::ros::framework::runtime::ServiceThread;
use crate::wire::lifecycle_msgs::Empty;
use crate::wire::robot_msgs::TriggerResponse;

/// The service's thread: dropping it stops the service.
pub struct TriggerService {
    _serving: ServiceThread,
}

/// Offers `~/<base>` on `node`: each call runs `on_call` (on the service's thread, before the
/// answer) and is answered `success` with `message`.
pub fn serve(
    node: &mut Node,
    base: &str,
    on_call: impl Fn() + Send + 'static,
    message: &str,
) -> Result<TriggerService> {
    let fq = node.fully_qualified_name();
    let full = format!("{fq}/{base}");
    let name =
        Name::new(&fq, base).map_err(|e| Error::dds(&full, "naming it", Debugged::of(&e)))?;
    let qos = ros2_client::QosProfile::publisher_default()
        .history(ros2_client::qos::History::KeepLast { depth: 1 });
    let server: Server<Empty, TriggerResponse> = node
        .create_server(
            ServiceMapping::Enhanced,
            &name,
            &ServiceTypeName::new("std_srvs", "Trigger"),
            qos.clone(),
            qos,
        )
        .map_err(|e| Error::dds(&full, "creating the service", e))?;
    let message = message.to_string();
    let serving = ServiceThread::spawn(base, move |stop| {
        futures::executor::block_on(async {
            let mut requests = pin!(server.receive_request_stream().take_until(stop));
            while let Some(r) = requests.next().await {
                let Ok((id, _)) = r else { continue };
                on_call();
                let answer = TriggerResponse {
                    success: true,
                    message: message.clone(),
                };
                if let Err(e) = server.send_response(id, answer) {
                    tracing::warn!("{full}: answering: {e:?}");
                }
            }
        })
    })?;
    Ok(TriggerService { _serving: serving })
}
