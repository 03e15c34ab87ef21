//! The web page the service serves: log in with a token, upload a recording (with a progress
//! bar), choose a task, modules and steps, follow jobs live (server-sent events), open each
//! job's report and download its artefacts. Server-rendered HTML and a little JavaScript, no
//! build step; it calls the same JSON API as any client, authenticated by an HttpOnly cookie.

use axum::Form;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{Html, IntoResponse, Redirect, Response};
use serde::Deserialize;

use crate::api::{COOKIE, Shared, cookie_token};
use crate::auth::Principal;

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

const STYLE: &str = "<style>
body{font-family:system-ui,sans-serif;max-width:64em;margin:1.5em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;width:100%}td,th{border-bottom:1px solid #eee;padding:.3em .5em;
text-align:left;font-size:.92em}progress{width:14em}.err{color:#b00020}.ok{color:#0a7d32}
fieldset{border:1px solid #ddd;margin:.6em 0}label{margin-right:1em}
textarea{width:100%;font-family:monospace}button{padding:.3em 1em}
code{background:#f3f3f3;padding:0 .2em}
</style>";

fn page(title: &str, body: &str) -> Html<String> {
    Html(format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width\"><title>{}</title>{STYLE}</head>\
         <body>{body}</body></html>\n",
        escape(title)
    ))
}

async fn principal(state: &Shared, headers: &HeaderMap) -> Option<Principal> {
    let token = cookie_token(headers)?;
    state
        .verifier
        .verify(&state.db, &token)
        .await
        .ok()
        .flatten()
}

fn login_page(message: &str) -> Html<String> {
    page(
        "watchlearn: log in",
        &format!(
            "<h1>watchlearn</h1><p>Teach a robot by demonstrating: upload a recording, \
             choose a task module, get a dataset, a policy and its evaluation.</p>\
             <form method=\"post\" action=\"/login\"><label>API token \
             <input id=\"token\" name=\"token\" type=\"password\" size=\"48\" autocomplete=\"off\"></label>\
             <button id=\"login\" type=\"submit\">Log in</button></form>\
             <p class=\"err\" id=\"login-error\">{}</p>\
             <p>An admin makes tokens with <code>watchlearn serve token create --role uploader --name NAME</code>.</p>",
            escape(message)
        ),
    )
}

#[derive(Debug, Deserialize)]
pub struct LoginForm {
    pub token: String,
}

/// `POST /login`: a valid token becomes the page's cookie.
pub async fn login(State(state): State<Shared>, Form(form): Form<LoginForm>) -> Response {
    let token = form.token.trim().to_string();
    match state.verifier.verify(&state.db, &token).await {
        Ok(Some(_)) => {
            let cookie = format!("{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/");
            ([(header::SET_COOKIE, cookie)], Redirect::to("/")).into_response()
        }
        _ => (
            StatusCode::UNAUTHORIZED,
            login_page("That token is not valid here."),
        )
            .into_response(),
    }
}

/// `POST /logout`.
pub async fn logout() -> Response {
    let cookie = format!("{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    ([(header::SET_COOKIE, cookie)], Redirect::to("/")).into_response()
}

/// `GET /`: the login form, or the service's page.
pub async fn index(State(state): State<Shared>, headers: HeaderMap) -> Response {
    let Some(p) = principal(&state, &headers).await else {
        return login_page("").into_response();
    };
    let modules: Vec<String> = watchlearn_pipeline::modules::list(&state.module_path)
        .into_iter()
        .filter_map(|m| m.ok())
        .map(|m| {
            let models: Vec<&str> = m.components().iter().map(|(k, _)| k.name()).collect();
            format!(
                "<label><input type=\"checkbox\" name=\"module\" value=\"{n}\"{checked}> {n} \
                 <small>({})</small></label><br>",
                escape(&models.join(" + ")),
                n = escape(&m.manifest.name),
                checked = if ["keypoints-small-64", "translate-place-64"]
                    .contains(&m.manifest.name.as_str())
                {
                    " checked"
                } else {
                    ""
                }
            )
        })
        .collect();
    let mut keypoint_modules: Vec<(bool, String)> =
        watchlearn_pipeline::modules::list(&state.module_path)
            .into_iter()
            .filter_map(|m| m.ok())
            .filter_map(|m| {
                m.component(watchlearn_pipeline::modules::ComponentKind::Keypoints)
                    .map(|c| (c.format.is_some(), m.manifest.name.clone()))
            })
            .collect();
    // The heat-map modules first (the default choice, as before); the hand landmark module
    // (keypoints-real, for real hands) after them, chosen from the list.
    keypoint_modules.sort_by_key(|(other_format, _)| *other_format);
    let keypoint_modules: Vec<String> = keypoint_modules
        .into_iter()
        .map(|(_, name)| format!("<option>{}</option>", escape(&name)))
        .collect();
    let body = format!(
        r#"<h1>watchlearn</h1>
<p>Logged in as <b>{name}</b> ({role}). <form style="display:inline" method="post" action="/logout"><button>Log out</button></form></p>
<h2>Upload a recording</h2>
<p>A RealSense <code>.bag</code> or <code>.db3</code>, or a <code>.zip</code> / <code>.tar</code> of an image folder (<code>rgb/</code>, <code>depth/</code>, <code>intrinsics.json</code>).</p>
<input type="file" id="file"> <button id="upload">Upload</button>
<progress id="upload-progress" max="1" value="0"></progress> <span id="upload-status"></span>
<h2>Recordings</h2>
<p>Label a recording's frames for a fine-tune of your own hand, guessed by <select id="label-module">{keypoint_modules}</select></p>
<table id="recordings"><thead><tr><th></th><th>id</th><th>file</th><th>kind</th><th>bytes</th><th></th></tr></thead><tbody></tbody></table>
<h2>New job</h2>
<fieldset><legend>Task</legend>
<label><input type="radio" name="task" value="place" checked> place</label>
<label><input type="radio" name="task" value="pour"> pour</label>
camera <input id="camera" value="front" size="8">
<span title="empty: the camera is located from the calibration board (watchlearn calibrate print) in each recording's first frames">pose in the robot frame</span> <input id="camera-pose" size="60" placeholder='empty: from the board, or {{"pos": [x, y, z], "quat_xyzw": [x, y, z, w]}}'>
<label title="the robot overlay's clean plate: the scene without the person, from each recording's first frames">clean plate from the first <input id="clean-plate-frames" type="number" min="1" size="4"> frames</label></fieldset>
<fieldset><legend>Modules</legend>{modules}</fieldset>
<fieldset><legend>Steps</legend>
<label><input type="checkbox" name="step" value="convert" checked> convert</label>
<label><input type="checkbox" name="step" value="dataset" checked> dataset</label>
<label><input type="checkbox" name="step" value="train" checked> train</label>
<label title="SQIL after BC, for the config's [run] sqil_steps"><input type="checkbox" id="sqil"> (and SQIL)</label>
<label><input type="checkbox" name="step" value="evaluate" checked> evaluate</label></fieldset>
<details><summary>Config (TOML over the quick profile)</summary><textarea id="config" rows="4" placeholder="[bc]&#10;epochs = 5"></textarea></details>
<p><button id="create-job">Start job on the ticked recordings</button> <span id="job-status"></span></p>
<h2>Jobs</h2>
<table id="jobs"><thead><tr><th>id</th><th>task</th><th>state</th><th>progress</th><th>results</th></tr></thead><tbody></tbody></table>
<script>{script}</script>"#,
        name = escape(&p.name),
        role = p.role.name(),
        modules = modules.join(""),
        keypoint_modules = keypoint_modules.join(""),
        script = SCRIPT,
    );
    page("watchlearn", &body).into_response()
}

const SCRIPT: &str = r#"
const $ = (id) => document.getElementById(id);
const esc = (s) => String(s).replace(/[&<>"']/g, c => ({'&':'&amp;','<':'&lt;','>':'&gt;','"':'&quot;',"'":'&#39;'}[c]));
async function api(path, options) {
  const r = await fetch(path, options);
  const body = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(body.error || r.statusText);
  return body;
}
async function loadRecordings() {
  const rows = await api('/api/recordings');
  $('recordings').tBodies[0].innerHTML = rows.map(r =>
    `<tr><td><input type="checkbox" class="pick" value="${esc(r.id)}" checked></td><td>${esc(r.id)}</td>` +
    `<td>${esc(r.file_name)}</td><td>${esc(r.kind)}</td><td>${r.size}</td>` +
    `<td><a class="label" href="/label/${esc(r.id)}/${esc(encodeURIComponent($('label-module').value))}/">label</a></td></tr>`).join('');
}
$('label-module').onchange = loadRecordings;
const sources = {};
function progressText(job) {
  const p = job.progress || {};
  const bar = (p.bars || []).filter(b => !b.done).pop();
  let text = p.stage ? `${p.stage} (${(p.stages_done||[]).length}/${(p.steps||[]).length} done)` : '';
  if (bar) text += ` ${bar.what} ${bar.position}/${bar.length || '?'} ${bar.detail || ''}`;
  return text;
}
function jobRow(job) {
  const links = (job.artefacts || []).map(a =>
    `<a class="artefact" href="/api/jobs/${esc(job.id)}/artefacts/${esc(a.name)}">${esc(a.name)}</a>`).join(' ');
  const err = job.error ? `<div class="err">${esc(job.error)}</div>` : '';
  const cls = job.state === 'succeeded' ? 'ok' : (job.state === 'failed' ? 'err' : '');
  return `<td>${esc(job.id)}</td><td>${esc(job.spec.request.task)}</td>` +
    `<td class="state ${cls}">${esc(job.state)}</td><td class="progress">${esc(progressText(job))}${err}</td><td>${links}</td>`;
}
function follow(job) {
  if (sources[job.id] || job.state === 'succeeded' || job.state === 'failed') return;
  const es = new EventSource(`/api/jobs/${job.id}/events`);
  sources[job.id] = es;
  es.addEventListener('progress', e => {
    const j = JSON.parse(e.data);
    const row = $('job-' + j.id);
    if (row && j.state !== 'succeeded' && j.state !== 'failed') {
      row.querySelector('.state').textContent = j.state;
      row.querySelector('.progress').textContent = progressText(j);
    }
  });
  es.addEventListener('end', () => { es.close(); delete sources[job.id]; loadJobs(); });
}
async function loadJobs() {
  const jobs = await api('/api/jobs');
  $('jobs').tBodies[0].innerHTML = jobs.map(j => `<tr id="job-${esc(j.id)}">${jobRow(j)}</tr>`).join('');
  jobs.forEach(follow);
}
$('upload').onclick = () => {
  const f = $('file').files[0];
  if (!f) { $('upload-status').textContent = 'choose a file first'; return; }
  $('upload-progress').value = 0;
  $('upload-status').textContent = 'uploading ' + f.name;
  $('upload-status').className = '';
  const xhr = new XMLHttpRequest();
  xhr.open('POST', '/api/recordings?name=' + encodeURIComponent(f.name));
  xhr.upload.onprogress = e => { if (e.lengthComputable) { $('upload-progress').value = e.loaded / e.total; } };
  xhr.onload = () => {
    let body = {}; try { body = JSON.parse(xhr.responseText); } catch (e) {}
    if (xhr.status === 200 || xhr.status === 201) {
      $('upload-progress').value = 1;
      $('upload-status').textContent = (xhr.status === 201 ? 'uploaded ' : 'already here: ') + body.id;
      $('upload-status').className = 'ok';
      loadRecordings();
    } else {
      $('upload-status').textContent = body.error || ('HTTP ' + xhr.status);
      $('upload-status').className = 'err';
    }
  };
  xhr.onerror = () => { $('upload-status').textContent = 'the upload failed'; };
  xhr.send(f);
};
$('create-job').onclick = async () => {
  const picked = (sel) => [...document.querySelectorAll(sel)].filter(e => e.checked).map(e => e.value);
  const request = {
    recordings: picked('.pick'),
    task: picked('input[name=task]')[0],
    modules: picked('input[name=module]'),
    steps: picked('input[name=step]'),
    camera: $('camera').value,
    config: $('config').value,
    sqil: $('sqil').checked,
  };
  try {
    if ($('camera-pose').value.trim()) request.camera_pose = JSON.parse($('camera-pose').value);
    if ($('clean-plate-frames').value) request.clean_plate_frames = parseInt($('clean-plate-frames').value, 10);
    const job = await api('/api/jobs', {method: 'POST', headers: {'Content-Type': 'application/json'}, body: JSON.stringify(request)});
    $('job-status').textContent = 'started ' + job.id;
    $('job-status').className = 'ok';
    loadJobs();
  } catch (e) {
    $('job-status').textContent = e.message;
    $('job-status').className = 'err';
  }
};
loadRecordings();
loadJobs();
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_from_users_is_escaped() {
        assert_eq!(
            escape("<script>alert('x')</script>&\""),
            "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt;&amp;&quot;"
        );
    }
}
