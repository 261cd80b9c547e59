//! The tools around the node set: the tap (every topic as one stream of CDR samples) under the
//! recorder and the live view (Foxglove WebSocket; `host_port` relays its port out of the
//! namespace), and the player.

pub mod host_port;
pub mod live_view;
pub mod player;
pub mod recorder;
pub mod tap;
