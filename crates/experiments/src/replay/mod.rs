//! `resdock replay`: one episode (or two, compared) as a self-contained HTML page.
//!
//! [`record_policy_episode`] runs one episode of a policy of Table 1 on one docking env and
//! [`record_demo_episode`] replays a dataset's demonstration; both record a [`ReplayFrame`] per
//! **control step** (10 Hz; frame 0 is the state after the reset, frame `k` the state after the
//! `k`-th step's 12 physics substeps): the world poses of the arm's rigid bodies, the segment
//! and the base as rapier holds them, and the task's numbers (pin tips, tilt, contact force,
//! the residual `α·u`, the success predicate, the hold counter, the failure class on the last
//! frame). [`replay_html`] writes the page: the vendored three.js (`vendor/three/`), the viewer
//! script and the recording, all inline, so it opens from disk with no network.
//!
//! The policies are built as the evaluation builds them (the same checkpoints, α, T_exec and DP
//! noise seed); a replay runs one env, so a DP-based episode's DDIM noise is drawn for one slot
//! and the episode can differ from the same seed's row in the Table 1 evaluation (which draws the
//! noise across `num_envs` slots). The expert's episode is the evaluation's exactly. The
//! report's gallery is therefore not re-simulated: the Table 1 evaluation records it as it runs
//! ([`in_eval`]: the first episode of each outcome class, in `eval/<policy>.gallery.json`).

mod episode;
mod gallery;
mod html;
mod in_eval;
mod record;
#[cfg(feature = "rerun")]
mod rrd;
mod scene;
mod select;

pub use episode::{pose7, ReplayEpisode, ReplayFrame};
pub use gallery::{gallery_picks, write_gallery, GalleryEntry};
pub use html::{live_html, replay_html, write_replay, REPLAY_FORMAT, THREE_VERSION};
pub use in_eval::{
    outcome_class, read_gallery_file, recorded_episode, recording_venv, FinishedEpisode,
    GalleryFile, GalleryRecorder, RecordingEnv, GALLERY_FORMAT,
};
pub use record::{record_demo_episode, record_policy_episode};
pub(crate) use record::{reset_frame, step_frame, tolerances};
#[cfg(feature = "rerun")]
pub use rrd::write_rrd;
pub use scene::{ReplayScene, SceneLink, ScenePrimitive};
pub use select::{replay_episodes, replay_title, ReplayOrigin, ReplayRequest};

#[cfg(test)]
mod tests;
