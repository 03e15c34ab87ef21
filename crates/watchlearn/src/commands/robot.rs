use std::path::Path;

use anyhow::{Context, bail};
use nalgebra::Isometry3;
use serde_json::{Value, json};
use watchlearn_sim::robot::RobotModel;

fn pose_json(pose: &Isometry3<f64>) -> Value {
    let t = pose.translation.vector;
    let q = pose.rotation.coords; // nalgebra stores quaternions as [i, j, k, w]
    json!({ "pos": [t.x, t.y, t.z], "quat_xyzw": [q.x, q.y, q.z, q.w] })
}

/// `watchlearn robot fk --joints FILE`.
pub fn fk(joints: &Path) -> anyhow::Result<()> {
    let name = joints.display();
    let text = std::fs::read_to_string(joints)
        .with_context(|| format!("cannot read joints file {name}"))?;
    let configs: Vec<Vec<f64>> = serde_json::from_str(&text).with_context(|| {
        format!("{name}: expected a JSON list of 7-number lists [[q1..q7], ...]")
    })?;
    if configs.is_empty() {
        bail!("{name}: the list of configurations is empty");
    }
    let model = RobotModel::panda();
    let (link8, hand) = (
        model.link_index("panda_link8")?,
        model.link_index("panda_hand")?,
    );
    let mut poses = Vec::new();
    let mut out = Vec::with_capacity(configs.len());
    for (i, q) in configs.iter().enumerate() {
        let q = model
            .check_config(q)
            .map_err(|e| anyhow::anyhow!("{name}: configuration {i} {e}"))?;
        model.link_poses_into(&q, 0.0, &mut poses);
        out.push(json!({ "q": q, "panda_link8": pose_json(&poses[link8]), "panda_hand": pose_json(&poses[hand]) }));
    }
    crate::output::println(&serde_json::to_string_pretty(&json!({ "configs": out }))?)
}
