//! Task modules (the paper's Fig. 2): what a developer or manufacturer ships for a task — a
//! pre-trained keypoint model, a translator, or both — as a folder with a `module.toml` that
//! says what the module is for (tasks, image size, cameras), how each model was made (data,
//! seeds, command), with which versions, and the SHA-256 of every file in it. A module whose
//! files do not match, or that is not made for the run's task and image size, is refused with
//! one line naming the file.
//!
//! Owns the manifest, the search path, verification, packing (`.tar.zst`) and installing. It
//! does not train or load models: `run` takes the verified folders of a module's components.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use watchlearn_sim::task::TaskKind;

use crate::keypoints::LabelsFile;
use crate::stages::sha256_hex;

/// The manifest's file name in a module folder.
pub const MANIFEST: &str = "module.toml";
/// The manifest format this version reads and writes.
pub const FORMAT: u32 = 1;
/// Environment variable: module folders to search, `:`-separated, instead of the defaults.
pub const PATH_ENV: &str = "WATCHLEARN_MODULE_PATH";

/// `module.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    /// The module's name: its folder's name, and what `--module` takes.
    pub name: String,
    /// 1 for a module made from scratch; one more than the module it was fine-tuned from.
    #[serde(default = "first_version")]
    pub version: u32,
    pub description: String,
    /// The tasks a run may use it for.
    pub tasks: Vec<TaskKind>,
    /// Side of the square images its models take.
    pub image_size: u32,
    /// The cameras its models have seen.
    pub cameras: Vec<String>,
    /// Versions it was made with ("watchlearn", "libtorch").
    pub versions: BTreeMap<String, String>,
    /// A pre-trained keypoint model (a `keypoints train` run folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<Component>,
    /// A pre-trained translator (a `translate train` run folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translator: Option<Component>,
    /// A pre-trained person segmenter for the robot overlay (a `segment train` run folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmenter: Option<Component>,
    /// SHA-256 (hex) of every file in the module but this manifest, by path inside it.
    pub files: BTreeMap<String, String>,
}

/// One model of a module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Component {
    /// Its run folder inside the module ("." for the module folder itself).
    pub path: String,
    /// What kind of model the folder holds: unset for a watchlearn run folder (a
    /// `keypoints train`, `translate train` or `segment train` run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<ComponentFormat>,
    /// How it was made.
    pub made: Provenance,
}

/// A model that is not a watchlearn run folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ComponentFormat {
    /// MediaPipe's hand landmark model as ONNX (`hand_landmark_full.onnx`, made by
    /// `scripts/setup-handlandmark`), run through ONNX Runtime on frames of any size.
    HandLandmarkOnnx,
}

/// The file of a [`ComponentFormat::HandLandmarkOnnx`] component, in its folder.
pub const HAND_LANDMARK_FILE: &str = "hand_landmark_full.onnx";

/// How a model was made, so that whoever receives it can make it again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// What it was trained on.
    pub data: String,
    /// The seeds of that data and of the training.
    pub seeds: Vec<u64>,
    /// The command that made it.
    pub command: String,
    /// The module whose model this one was fine-tuned from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuned_from: Option<TunedFrom>,
    /// The labels files it was fine-tuned on, as they were when training began.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tuned_on: Vec<LabelsFile>,
    /// The labels set aside to check the fine-tune (never trained on), as they were packed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out: Option<LabelsFile>,
}

/// The module a fine-tuned model started from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedFrom {
    pub module: String,
    pub version: u32,
    /// Its `module.toml`'s SHA-256, which pins its every file.
    pub manifest_sha256: String,
}

fn first_version() -> u32 {
    1
}

/// A module found on disk (its manifest read, its files not yet checked).
#[derive(Debug, Clone)]
pub struct Module {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

/// Which model a run takes from a module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ComponentKind {
    Keypoints,
    Translator,
    Segmenter,
}

impl ComponentKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Keypoints => "keypoints",
            Self::Translator => "translator",
            Self::Segmenter => "segmenter",
        }
    }
}

/// The folders searched for modules, in order: `WATCHLEARN_MODULE_PATH` if set, else the
/// working directory's `models/` (a clone of the repository) and then the user's data folder
/// (`~/.local/share/watchlearn/modules` on Linux), where `module install` puts modules.
pub fn search_path() -> Vec<PathBuf> {
    if let Some(path) = std::env::var_os(PATH_ENV) {
        return std::env::split_paths(&path).collect();
    }
    let mut dirs = vec![PathBuf::from("models")];
    dirs.extend(user_dir());
    dirs
}

/// Where `module install` puts modules by default.
pub fn user_dir() -> Option<PathBuf> {
    dirs::data_dir().map(|d| d.join("watchlearn").join("modules"))
}

impl Module {
    /// Reads the manifest of the module folder `dir`.
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let manifest: Manifest = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message().trim()))?;
        if manifest.format != FORMAT {
            bail!(
                "{}: module format {}, this watchlearn reads format {FORMAT}",
                path.display(),
                manifest.format
            );
        }
        let folder = dir.file_name().map(|n| n.to_string_lossy().into_owned());
        if folder.as_deref() != Some(manifest.name.as_str()) {
            bail!(
                "{}: names the module {:?} but its folder is {:?}",
                path.display(),
                manifest.name,
                folder.unwrap_or_default()
            );
        }
        for (kind, component) in [
            (ComponentKind::Keypoints, &manifest.keypoints),
            (ComponentKind::Translator, &manifest.translator),
            (ComponentKind::Segmenter, &manifest.segmenter),
        ] {
            if let Some(c) = component {
                check_inside(&path, &c.path, kind.name())?;
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// The module called `name` in the first folder of `path` that holds one.
    pub fn find(name: &str, path: &[PathBuf]) -> anyhow::Result<Self> {
        if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
            bail!("module name {name:?}: a module is named by its folder's name");
        }
        for dir in path {
            let candidate = dir.join(name);
            if candidate.join(MANIFEST).is_file() {
                return Self::open(&candidate);
            }
        }
        let searched: Vec<String> = path.iter().map(|p| p.display().to_string()).collect();
        bail!(
            "no module {name:?} in {} (installed modules: `watchlearn module list`)",
            searched.join(", ")
        )
    }

    /// Every file's SHA-256 against the manifest: a changed, missing or unlisted file is an
    /// error naming it.
    pub fn verify(&self) -> anyhow::Result<()> {
        let manifest_path = self.dir.join(MANIFEST);
        let found = files_in(&self.dir)?;
        for (name, expected) in &self.manifest.files {
            let path = self.dir.join(name);
            if !found.contains(name) {
                // A file made on the user's machine (a converted model) says how to make it.
                let made_by = self
                    .components()
                    .into_iter()
                    .find(|(_, c)| c.format.is_some())
                    .map(|(_, c)| format!(" (made by `{}`)", c.made.command))
                    .unwrap_or_default();
                bail!(
                    "{}: listed in {} but missing{made_by}",
                    path.display(),
                    manifest_path.display()
                );
            }
            let actual = file_sha256(&path)?;
            if &actual != expected {
                bail!(
                    "{}: SHA-256 {actual} does not match {} ({expected}): the file was changed",
                    path.display(),
                    manifest_path.display()
                );
            }
        }
        if let Some(extra) = found.iter().find(|f| !self.manifest.files.contains_key(*f)) {
            bail!(
                "{}: not listed in {} (a module holds only the files its manifest names)",
                self.dir.join(extra).display(),
                manifest_path.display()
            );
        }
        for (kind, component) in self.components() {
            let dir = self.dir.join(&component.path);
            if !dir.is_dir() {
                bail!(
                    "{}: the {} folder it names is missing",
                    manifest_path.display(),
                    kind.name()
                );
            }
        }
        Ok(())
    }

    /// The module's `kind` model, if it holds one.
    pub fn component(&self, kind: ComponentKind) -> Option<&Component> {
        match kind {
            ComponentKind::Keypoints => self.manifest.keypoints.as_ref(),
            ComponentKind::Translator => self.manifest.translator.as_ref(),
            ComponentKind::Segmenter => self.manifest.segmenter.as_ref(),
        }
    }

    /// The models the module holds.
    pub fn components(&self) -> Vec<(ComponentKind, &Component)> {
        [
            (ComponentKind::Keypoints, &self.manifest.keypoints),
            (ComponentKind::Translator, &self.manifest.translator),
            (ComponentKind::Segmenter, &self.manifest.segmenter),
        ]
        .into_iter()
        .filter_map(|(k, c)| c.as_ref().map(|c| (k, c)))
        .collect()
    }

    /// The run folder of the module's `kind` model, after checking that the module is made
    /// for `task` at `image_size` (whether it is whole is [`Module::verify`]'s).
    pub fn component_for(
        &self,
        kind: ComponentKind,
        task: TaskKind,
        image_size: u32,
    ) -> anyhow::Result<Option<PathBuf>> {
        let Some(component) = self.component(kind) else {
            return Ok(None);
        };
        let manifest = self.dir.join(MANIFEST);
        if !self.manifest.tasks.contains(&task) {
            let tasks: Vec<&str> = self.manifest.tasks.iter().map(|t| t.name()).collect();
            bail!(
                "{}: module {} is for {}, not {}",
                manifest.display(),
                self.manifest.name,
                tasks.join(" and "),
                task.name()
            );
        }
        // A hand landmark model takes frames of any size.
        if self.manifest.image_size != image_size && component.format.is_none() {
            bail!(
                "{}: module {} takes {}² images, the run makes {image_size}²",
                manifest.display(),
                self.manifest.name,
                self.manifest.image_size
            );
        }
        Ok(Some(self.dir.join(&component.path)))
    }

    /// Writes the module as a `.tar.zst` archive at `out` (atomically), its files under
    /// `<name>/`; the module is verified first, so that only whole modules travel.
    pub fn pack(&self, out: &Path) -> anyhow::Result<()> {
        self.verify()?;
        crate::io::write_atomically(out, |temp| {
            let file = std::fs::File::create(temp)
                .with_context(|| format!("cannot create {}", temp.display()))?;
            let encoder = zstd::Encoder::new(file, 19)
                .with_context(|| format!("cannot compress into {}", temp.display()))?;
            let mut archive = tar::Builder::new(encoder);
            archive.mode(tar::HeaderMode::Deterministic);
            let mut names: Vec<String> = self.manifest.files.keys().cloned().collect();
            names.push(MANIFEST.into());
            names.sort();
            for name in names {
                archive
                    .append_path_with_name(
                        self.dir.join(&name),
                        Path::new(&self.manifest.name).join(&name),
                    )
                    .with_context(|| format!("cannot pack {}", self.dir.join(&name).display()))?;
            }
            let encoder = archive
                .into_inner()
                .with_context(|| format!("cannot write {}", temp.display()))?;
            encoder
                .finish()
                .with_context(|| format!("cannot write {}", temp.display()))?;
            Ok(())
        })
    }
}

/// Unpacks a `module pack` archive into `modules_dir/<name>`; the module is verified before
/// it appears there, and an existing module of that name is left alone (an error).
pub fn install(archive: &Path, modules_dir: &Path) -> anyhow::Result<Module> {
    std::fs::create_dir_all(modules_dir)
        .with_context(|| format!("cannot create {}", modules_dir.display()))?;
    let staging = tempdir_in(modules_dir)?;
    let result = (|| {
        let file = std::fs::File::open(archive)
            .with_context(|| format!("cannot read {}", archive.display()))?;
        let decoder = zstd::Decoder::new(file)
            .with_context(|| format!("{}: not a zstd archive", archive.display()))?;
        // `unpack` refuses entries that would land outside the folder (absolute or `..`).
        tar::Archive::new(decoder)
            .unpack(&staging)
            .with_context(|| format!("{}: not a module archive", archive.display()))?;
        let mut roots = std::fs::read_dir(&staging)
            .with_context(|| format!("cannot read {}", staging.display()))?
            .collect::<Result<Vec<_>, _>>()?;
        if roots.len() != 1 || !roots[0].path().is_dir() {
            bail!(
                "{}: a module archive holds one folder, the module",
                archive.display()
            );
        }
        let unpacked = roots.remove(0).path();
        let module = Module::open(&unpacked)
            .with_context(|| format!("{}: not a module archive", archive.display()))?;
        module
            .verify()
            .with_context(|| format!("{}: damaged", archive.display()))?;
        let target = modules_dir.join(&module.manifest.name);
        if target.exists() {
            bail!(
                "{}: a module of that name is installed already (remove it first)",
                target.display()
            );
        }
        std::fs::rename(&unpacked, &target)
            .with_context(|| format!("cannot install into {}", target.display()))?;
        Module::open(&target)
    })();
    let _ = std::fs::remove_dir_all(&staging);
    result
}

/// The module `base` with its keypoint model replaced by the `keypoints train` run `run`,
/// fine-tuned from it: a new version, named `name`, made in `parent/name` (which must not
/// exist) and sealed. Its manifest records the module it came from, the labels files the run
/// was tuned on (SHA-256 as training began) and the held-out labels beside them, which must
/// share no image with them.
pub fn fine_tuned(base: &Module, run: &Path, name: &str, parent: &Path) -> anyhow::Result<Module> {
    base.verify()?;
    if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
        bail!("module name {name:?}: a module is named by its folder's name");
    }
    if name == base.manifest.name {
        bail!("a fine-tuned module needs a name of its own (--as NAME), not {name:?}");
    }
    let Some(base_keypoints) = base.component(ComponentKind::Keypoints) else {
        bail!(
            "{}: module {} holds no keypoint model to fine-tune",
            base.dir.join(MANIFEST).display(),
            base.manifest.name
        );
    };
    let base_keypoints = base_keypoints.clone();
    let origin = crate::keypoints::run_origin(run)?;
    let base_dir = base.dir.join(&base_keypoints.path);
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    match &origin.init_model {
        Some(init) if same(init, &base_dir) => {}
        Some(init) => bail!(
            "{}: fine-tuned from {}, not from module {}'s keypoint model ({})",
            run.display(),
            init.display(),
            base.manifest.name,
            base_dir.display()
        ),
        None => bail!(
            "{}: trained from scratch, not fine-tuned from module {} (keypoints train \
             --init-model {})",
            run.display(),
            base.manifest.name,
            base_dir.display()
        ),
    }
    let size = base.manifest.image_size as i64;
    if origin.image_size != [size, size] {
        bail!(
            "{}: takes {}×{} images, module {} {size}²",
            run.display(),
            origin.image_size[1],
            origin.image_size[0],
            base.manifest.name
        );
    }
    if origin.labels.is_empty() {
        bail!(
            "{}: trained on no labels file (.json) to record; a fine-tune for a person's hand \
             is made from `watchlearn label`'s",
            run.display()
        );
    }
    let held_out = held_out_of(&origin.labels, &origin.labelled_images)?;
    let target = parent.join(name);
    if target.exists() {
        bail!("{}: already there", target.display());
    }
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    let staging = tempdir_in(parent)?;
    let result = (|| {
        let dir = staging.join(name);
        std::fs::create_dir_all(&dir)?;
        // The run's own files (not its optimizer state or per-epoch copies) become the
        // module's keypoint model at its root; the other models are copied as they are.
        for entry in
            std::fs::read_dir(run).with_context(|| format!("cannot read {}", run.display()))?
        {
            let path = entry?.path();
            let file = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if path.is_file() && !file.starts_with('.') && file != "optimizer.safetensors" {
                std::fs::copy(&path, dir.join(&file))
                    .with_context(|| format!("cannot copy {}", path.display()))?;
            }
        }
        for (kind, component) in base.components() {
            if kind == ComponentKind::Keypoints {
                continue;
            }
            if component.path == "." {
                bail!(
                    "{}: its {} model is the module folder itself; a fine-tuned keypoint model \
                     cannot be added beside it",
                    base.dir.join(MANIFEST).display(),
                    kind.name()
                );
            }
            copy_tree(&base.dir.join(&component.path), &dir.join(&component.path))?;
        }
        let images: usize = origin.labels.iter().map(|l| l.images).sum();
        let files: Vec<String> = origin
            .labels
            .iter()
            .map(|l| l.file.display().to_string())
            .collect();
        let mut manifest = base.manifest.clone();
        manifest.name = name.to_string();
        manifest.version = base.manifest.version + 1;
        manifest.description = format!(
            "{} — fine-tuned on {images} labelled frames ({})",
            base.manifest.description,
            files.join(", ")
        );
        manifest.versions = BTreeMap::from([
            ("watchlearn".into(), env!("CARGO_PKG_VERSION").into()),
            (
                "libtorch".into(),
                // The version without its build ("+cpu", "+cu130"): the weights do not depend on it.
                watchlearn_nn::LibtorchInfo::collect()
                    .version
                    .split('+')
                    .next()
                    .unwrap_or_default()
                    .to_string(),
            ),
        ]);
        let data: Vec<String> = origin
            .data
            .iter()
            .map(|d| d.display().to_string())
            .collect();
        manifest.keypoints = Some(Component {
            format: None,
            path: ".".into(),
            made: Provenance {
                data: format!(
                    "{images} labelled frames; started from module {} version {}",
                    base.manifest.name, base.manifest.version
                ),
                seeds: base_keypoints.made.seeds.clone(),
                command: format!(
                    "watchlearn keypoints train --data {} --init-model {} ({} epochs); \
                     watchlearn module pack {} --keypoints {} --as {name}",
                    data.join(" --data "),
                    base_dir.display(),
                    origin.epochs_done,
                    base.manifest.name,
                    run.display()
                ),
                tuned_from: Some(TunedFrom {
                    module: base.manifest.name.clone(),
                    version: base.manifest.version,
                    manifest_sha256: file_sha256(&base.dir.join(MANIFEST))?,
                }),
                tuned_on: origin.labels.clone(),
                held_out,
            },
        });
        manifest.files = BTreeMap::new();
        write_manifest(&dir, &manifest)?;
        seal(&dir)?;
        std::fs::rename(&dir, &target)
            .with_context(|| format!("cannot move the module into {}", target.display()))?;
        Module::open(&target)
    })();
    let _ = std::fs::remove_dir_all(&staging);
    result
}

/// The held-out labels beside the first of `labels` that has them, checked to share no image
/// with `trained` (the images `labels` held when the run began: a labels file goes on
/// changing after).
fn held_out_of(labels: &[LabelsFile], trained: &[PathBuf]) -> anyhow::Result<Option<LabelsFile>> {
    let trained: std::collections::BTreeSet<&PathBuf> = trained.iter().collect();
    for l in labels {
        let path = crate::keypoints::held_out_labels_path(&l.file);
        if !path.is_file() {
            continue;
        }
        let record = LabelsFile::of(&path)?;
        if let Some(shared) = watchlearn_data::read_coco_keypoints(&path)?
            .into_iter()
            .find(|image| std::path::absolute(&image.rgb).is_ok_and(|rgb| trained.contains(&rgb)))
        {
            bail!(
                "{}: holds {}, which the model was trained on: held-out labels must be new to it",
                path.display(),
                shared.rgb.display()
            );
        }
        return Ok(Some(record));
    }
    Ok(None)
}

fn copy_tree(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    for entry in
        std::fs::read_dir(from).with_context(|| format!("cannot read {}", from.display()))?
    {
        let path = entry?.path();
        let target = to.join(path.file_name().expect("an entry has a name"));
        if path.is_dir() {
            copy_tree(&path, &target)?;
        } else {
            std::fs::copy(&path, &target)
                .with_context(|| format!("cannot copy {}", path.display()))?;
        }
    }
    Ok(())
}

fn write_manifest(dir: &Path, manifest: &Manifest) -> anyhow::Result<()> {
    let text = toml::to_string_pretty(manifest).context("module.toml as TOML")?;
    crate::io::write_text(
        &dir.join(MANIFEST),
        &format!(
            "# A watchlearn task module (docs/modules.md). [files] is written by `watchlearn \
             module seal`.\n{text}"
        ),
    )
}

/// Recomputes `[files]` of the module in `dir` from what is there now and rewrites its
/// manifest: what a module's author runs after changing it, before packing.
pub fn seal(dir: &Path) -> anyhow::Result<Module> {
    let mut module = Module::open(dir)?;
    let mut files = BTreeMap::new();
    for name in files_in(dir)? {
        files.insert(name.clone(), file_sha256(&dir.join(&name))?);
    }
    module.manifest.files = files;
    write_manifest(dir, &module.manifest)?;
    Ok(module)
}

/// The modules in every folder of `path`, first ones first (a name found twice: the first
/// wins, as for `find`); folders without a readable manifest are skipped.
pub fn list(path: &[PathBuf]) -> Vec<anyhow::Result<Module>> {
    let mut seen = std::collections::BTreeSet::new();
    let mut modules = Vec::new();
    for dir in path {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(MANIFEST).is_file())
            .collect();
        dirs.sort();
        for d in dirs {
            let name = d.file_name().map(|n| n.to_string_lossy().into_owned());
            if name.is_some_and(|n| seen.insert(n)) {
                modules.push(Module::open(&d));
            }
        }
    }
    modules
}

impl std::fmt::Display for Module {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = &self.manifest;
        let tasks: Vec<&str> = m.tasks.iter().map(|t| t.name()).collect();
        writeln!(
            f,
            "{} version {} ({})",
            m.name,
            m.version,
            self.dir.display()
        )?;
        writeln!(f, "  {}", m.description)?;
        writeln!(
            f,
            "  tasks {}; {}² images; cameras {}",
            tasks.join(", "),
            m.image_size,
            m.cameras.join(", ")
        )?;
        let versions: Vec<String> = m.versions.iter().map(|(k, v)| format!("{k} {v}")).collect();
        writeln!(f, "  made with {}", versions.join(", "))?;
        for (kind, c) in self.components() {
            writeln!(f, "  {} in {}:", kind.name(), c.path)?;
            writeln!(f, "    data: {}", c.made.data)?;
            writeln!(f, "    seeds: {:?}", c.made.seeds)?;
            writeln!(f, "    command: {}", c.made.command)?;
            if let Some(from) = &c.made.tuned_from {
                writeln!(
                    f,
                    "    fine-tuned from: {} version {} (module.toml SHA-256 {})",
                    from.module, from.version, from.manifest_sha256
                )?;
            }
            for labels in &c.made.tuned_on {
                writeln!(
                    f,
                    "    tuned on: {} ({} images, SHA-256 {})",
                    labels.file.display(),
                    labels.images,
                    labels.sha256
                )?;
            }
            if let Some(labels) = &c.made.held_out {
                writeln!(
                    f,
                    "    held out: {} ({} images, SHA-256 {})",
                    labels.file.display(),
                    labels.images,
                    labels.sha256
                )?;
            }
        }
        write!(f, "  {} files", m.files.len())
    }
}

fn check_inside(manifest: &Path, relative: &str, what: &str) -> anyhow::Result<()> {
    let p = Path::new(relative);
    if p.is_absolute()
        || p.components()
            .any(|c| matches!(c, std::path::Component::ParentDir))
    {
        bail!(
            "{}: {what} path {relative:?} must be inside the module",
            manifest.display()
        );
    }
    Ok(())
}

/// Every regular file under `dir` but the manifest, as `/`-separated relative paths.
fn files_in(dir: &Path) -> anyhow::Result<std::collections::BTreeSet<String>> {
    fn walk(
        root: &Path,
        dir: &Path,
        out: &mut std::collections::BTreeSet<String>,
    ) -> anyhow::Result<()> {
        let entries =
            std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
        for entry in entries {
            let path = entry?.path();
            if path.is_dir() {
                walk(root, &path, out)?;
            } else {
                let relative = path.strip_prefix(root).expect("under root");
                let name = relative
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy())
                    .collect::<Vec<_>>()
                    .join("/");
                if name != MANIFEST {
                    out.insert(name);
                }
            }
        }
        Ok(())
    }
    let mut out = std::collections::BTreeSet::new();
    walk(dir, dir, &mut out)?;
    Ok(out)
}

fn file_sha256(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(sha256_hex(&bytes))
}

/// A fresh hidden folder inside `parent` (on its file system, so the final rename is atomic).
fn tempdir_in(parent: &Path) -> anyhow::Result<PathBuf> {
    for attempt in 0..100u32 {
        let dir = parent.join(format!(".installing-{}-{attempt}", std::process::id()));
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e)
                    .with_context(|| format!("cannot create a folder in {}", parent.display()));
            }
        }
    }
    bail!("cannot create a staging folder in {}", parent.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn module(root: &Path, name: &str) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(dir.join("checkpoints")).unwrap();
        std::fs::write(dir.join("checkpoint.safetensors"), b"weights").unwrap();
        std::fs::write(dir.join("checkpoints/epoch_0001.safetensors"), b"g").unwrap();
        let manifest = Manifest {
            format: FORMAT,
            name: name.into(),
            version: 1,
            description: "a test module".into(),
            tasks: vec![TaskKind::Place],
            image_size: 64,
            cameras: vec!["front".into()],
            versions: BTreeMap::from([("watchlearn".into(), "0.1.0".into())]),
            keypoints: Some(Component {
                format: None,
                path: ".".into(),
                made: Provenance {
                    data: "none".into(),
                    seeds: vec![1],
                    command: "none".into(),
                    tuned_from: None,
                    tuned_on: Vec::new(),
                    held_out: None,
                },
            }),
            translator: None,
            segmenter: None,
            files: BTreeMap::new(),
        };
        std::fs::write(dir.join(MANIFEST), toml::to_string(&manifest).unwrap()).unwrap();
        seal(&dir).unwrap();
        dir
    }

    #[test]
    fn a_sealed_module_verifies_and_one_changed_byte_names_the_file() {
        let root = tempfile::tempdir().unwrap();
        let dir = module(root.path(), "kp");
        let m = Module::find("kp", &[root.path().to_path_buf()]).unwrap();
        m.verify().unwrap();
        let mut bytes = std::fs::read(dir.join("checkpoints/epoch_0001.safetensors")).unwrap();
        bytes[0] ^= 1;
        std::fs::write(dir.join("checkpoints/epoch_0001.safetensors"), bytes).unwrap();
        let err = m.verify().unwrap_err().to_string();
        assert!(err.contains("checkpoints/epoch_0001.safetensors"), "{err}");
        assert!(err.contains("does not match"), "{err}");
        assert!(!err.contains('\n'), "{err}");
        std::fs::write(dir.join("extra.txt"), b"x").unwrap();
        seal(&dir).unwrap();
        Module::open(&dir).unwrap().verify().unwrap();
        std::fs::write(dir.join("stray.txt"), b"x").unwrap();
        let err = Module::open(&dir)
            .unwrap()
            .verify()
            .unwrap_err()
            .to_string();
        assert!(err.contains("stray.txt: not listed"), "{err}");
    }

    #[test]
    fn pack_and_install_round_trip_and_refuse_a_second_install() {
        let root = tempfile::tempdir().unwrap();
        let dir = module(root.path(), "kp");
        let archive = root.path().join("kp.tar.zst");
        Module::open(&dir).unwrap().pack(&archive).unwrap();
        let into = root.path().join("installed");
        let installed = install(&archive, &into).unwrap();
        installed.verify().unwrap();
        assert_eq!(installed.dir, into.join("kp"));
        assert_eq!(
            std::fs::read(into.join("kp/checkpoint.safetensors")).unwrap(),
            b"weights"
        );
        assert_eq!(installed.manifest, Module::open(&dir).unwrap().manifest);
        let err = format!("{:#}", install(&archive, &into).unwrap_err());
        assert!(err.contains("installed already"), "{err}");
        // Nothing half-unpacked is left beside the modules.
        let left: Vec<_> = std::fs::read_dir(&into).unwrap().collect();
        assert_eq!(left.len(), 1);
    }

    #[test]
    fn a_module_for_another_task_or_size_is_refused_naming_its_manifest() {
        let root = tempfile::tempdir().unwrap();
        module(root.path(), "kp");
        let m = Module::find("kp", &[root.path().to_path_buf()]).unwrap();
        let err = m
            .component_for(ComponentKind::Keypoints, TaskKind::Pour, 64)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("module.toml: module kp is for place, not pour"),
            "{err}"
        );
        let err = m
            .component_for(ComponentKind::Keypoints, TaskKind::Place, 128)
            .unwrap_err()
            .to_string();
        assert!(err.contains("takes 64² images"), "{err}");
        assert!(
            m.component_for(ComponentKind::Translator, TaskKind::Place, 64)
                .unwrap()
                .is_none()
        );
        let kp = m
            .component_for(ComponentKind::Keypoints, TaskKind::Place, 64)
            .unwrap();
        assert_eq!(kp, Some(root.path().join("kp").join(".")));
        let err = Module::find("nope", &[root.path().to_path_buf()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("no module \"nope\""), "{err}");
    }
}
