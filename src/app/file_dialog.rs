//! A file chooser drawn by egui itself, so that no system library or desktop portal is needed:
//! a folder's entries (folders first, files filtered by extension), Up, a name to type, and the
//! choice. The folder is read when it changes, never per frame.

use egui::Ui;
use std::path::{Path, PathBuf};

/// Whether the chosen file is read (it must exist) or written (it may be new).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Open,
    Save,
}

/// What the dialog answered this frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    Chosen(PathBuf),
    Cancelled,
}

/// A folder's entry as listed.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Entry {
    name: String,
    is_dir: bool,
}

pub struct FileDialog {
    pub title: String,
    pub mode: Mode,
    /// The folder shown, and the folder field as typed.
    pub dir: PathBuf,
    pub dir_text: String,
    /// The file's name as typed (or clicked).
    pub name: String,
    /// The extensions listed, without the dot; the first is added to a name typed without one
    /// when saving.
    pub extensions: Vec<&'static str>,
    entries: Vec<Entry>,
    /// The folder `entries` were read from.
    read: Option<PathBuf>,
    pub error: Option<String>,
}

impl FileDialog {
    pub fn new(
        title: &str,
        mode: Mode,
        dir: &Path,
        name: &str,
        extensions: &[&'static str],
    ) -> Self {
        Self {
            title: title.to_string(),
            mode,
            dir: dir.to_path_buf(),
            dir_text: dir.display().to_string(),
            name: name.to_string(),
            extensions: extensions.to_vec(),
            entries: Vec::new(),
            read: None,
            error: None,
        }
    }

    /// Shows the folder `dir` (read now).
    pub fn enter(&mut self, dir: PathBuf) {
        self.dir_text = dir.display().to_string();
        self.dir = dir;
        self.read = None;
    }

    fn refresh(&mut self) {
        if self.read.as_ref() == Some(&self.dir) {
            return;
        }
        self.read = Some(self.dir.clone());
        self.error = None;
        match list(&self.dir, &self.extensions) {
            Ok(e) => self.entries = e,
            Err(e) => {
                self.entries.clear();
                self.error = Some(format!("{}: {e}", self.dir.display()));
            }
        }
    }

    /// The file the typed name designates: relative to the folder shown, with the first
    /// extension added when saving a name that has none (`export` → `export.csv`).
    pub fn target(&self) -> Option<PathBuf> {
        let name = self.name.trim();
        if name.is_empty() {
            return None;
        }
        let mut p = self.dir.join(name);
        if self.mode == Mode::Save && p.extension().is_none() && !p.is_dir() {
            if let Some(ext) = self.extensions.first() {
                p.set_extension(ext);
            }
        }
        Some(p)
    }

    /// The choice of the typed name, or why it cannot be taken.
    fn choose(&self) -> Result<PathBuf, String> {
        let p = self
            .target()
            .ok_or_else(|| "type or click a file name first".to_string())?;
        if p.is_dir() {
            return Err(format!("{} is a folder", p.display()));
        }
        match self.mode {
            Mode::Open if !p.is_file() => Err(format!("{}: no such file", p.display())),
            Mode::Save if !p.parent().is_some_and(Path::is_dir) => {
                Err(format!("{}: its folder does not exist", p.display()))
            }
            _ => Ok(p),
        }
    }

    /// Draws the dialog as a window; `Some` once the operator chose or cancelled.
    pub fn show(&mut self, ctx: &egui::Context) -> Option<Answer> {
        self.refresh();
        let mut open = true;
        let mut answer = None;
        egui::Window::new(self.title.clone())
            .id(egui::Id::unique("file-dialog"))
            .open(&mut open)
            .collapsible(false)
            .anchor(egui::Align2::CENTER_CENTER, [0.0, 0.0])
            .default_size([520.0, 380.0])
            .show(ctx, |ui| answer = self.contents_ui(ui));
        if !open || ctx.input(|i| i.key_pressed(egui::Key::Escape)) {
            return Some(Answer::Cancelled);
        }
        answer
    }

    /// The folder row, the list, the name row and the buttons.
    fn contents_ui(&mut self, ui: &mut Ui) -> Option<Answer> {
        let mut answer = None;
        ui.horizontal(|ui| {
            if ui.button("Up").on_hover_text("The parent folder").clicked() {
                if let Some(parent) = self.dir.parent().map(Path::to_path_buf) {
                    self.enter(parent);
                }
            }
            let l = ui.label("Folder");
            let r = ui
                .add(egui::TextEdit::singleline(&mut self.dir_text).desired_width(380.0))
                .labelled_by(l.id);
            if r.lost_focus() && Path::new(self.dir_text.trim()) != self.dir {
                let dir = PathBuf::from(self.dir_text.trim());
                self.enter(dir);
            }
        });
        ui.separator();
        let mut entered = None;
        egui::ScrollArea::vertical()
            .max_height(240.0)
            .min_scrolled_height(240.0)
            .auto_shrink([false, false])
            .show(ui, |ui| {
                if self.entries.is_empty() {
                    ui.weak(format!("no folder and no {} file here", self.filter_text()));
                }
                for e in &self.entries {
                    if e.is_dir {
                        if ui.selectable_label(false, format!("{}/", e.name)).clicked() {
                            entered = Some(self.dir.join(&e.name));
                        }
                        continue;
                    }
                    let r = ui.selectable_label(self.name == e.name, &e.name);
                    if r.clicked() {
                        self.name = e.name.clone();
                    }
                    if r.double_clicked() {
                        answer = Some(Answer::Chosen(self.dir.join(&e.name)));
                    }
                }
            });
        if let Some(d) = entered {
            self.enter(d);
        }
        ui.separator();
        ui.horizontal(|ui| {
            let l = ui.label("File name");
            let r = ui
                .add(egui::TextEdit::singleline(&mut self.name).desired_width(300.0))
                .labelled_by(l.id);
            ui.weak(self.filter_text());
            let enter = r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
            let label = match self.mode {
                Mode::Open => "Open file",
                Mode::Save => "Save file",
            };
            if ui.button(label).clicked() || enter {
                match self.choose() {
                    Ok(p) => answer = Some(Answer::Chosen(p)),
                    Err(e) => self.error = Some(e),
                }
            }
            if ui.button("Cancel").clicked() {
                answer = Some(Answer::Cancelled);
            }
        });
        if let Some(e) = &self.error {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
        answer
    }

    fn filter_text(&self) -> String {
        let exts: Vec<String> = self.extensions.iter().map(|e| format!("*.{e}")).collect();
        exts.join(", ")
    }
}

/// The folders of `dir` and its files with one of `extensions` (all files if none), hidden
/// ones left out, folders first, each group by name.
fn list(dir: &Path, extensions: &[&str]) -> std::io::Result<Vec<Entry>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let Ok(e) = e else { continue };
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let is_dir = e.path().is_dir();
        let wanted = extensions.is_empty()
            || Path::new(&name)
                .extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| extensions.iter().any(|w| w.eq_ignore_ascii_case(x)));
        if is_dir || wanted {
            out.push(Entry { name, is_dir });
        }
    }
    out.sort_by(|a, b| (!a.is_dir, &a.name).cmp(&(!b.is_dir, &b.name)));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Folders first, then the files of the wanted extensions; a name saved without one gets
    /// the first; an open needs an existing file.
    #[test]
    fn lists_filters_and_names_the_target() {
        let dir = std::env::temp_dir().join(format!("pam-file-dialog-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        for f in ["b.rec", "a.rrd", "notes.txt", ".hidden.rec"] {
            std::fs::write(dir.join(f), "").unwrap();
        }
        let names: Vec<String> = list(&dir, &["rec", "rrd"])
            .unwrap()
            .into_iter()
            .map(|e| e.name)
            .collect();
        assert_eq!(names, ["sub", "a.rrd", "b.rec"]);
        let mut d = FileDialog::new("Save", Mode::Save, &dir, "export", &["csv"]);
        assert_eq!(d.target(), Some(dir.join("export.csv")));
        assert_eq!(d.choose(), Ok(dir.join("export.csv")));
        d.name = "sub".into();
        assert!(d.choose().is_err(), "a folder is not a file");
        let mut o = FileDialog::new("Open", Mode::Open, &dir, "absent.rec", &["rec"]);
        assert!(o.choose().is_err());
        o.name = "b.rec".into();
        assert_eq!(o.choose(), Ok(dir.join("b.rec")));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
