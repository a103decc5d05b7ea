//! Response bodies of the job resources (fits, studies and uncertainty runs).

use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use utoipa::{IntoParams, ToSchema};

use crate::store::{JobKind, JobRecord, JobStatus, JobSummaryRecord};

use super::jobs::{JobProgress, LiveState};

/// The state every job resource (fit or study) carries.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct JobState {
    /// Job id (a UUID).
    pub id: String,
    /// Lifecycle status.
    pub status: JobStatus,
    /// The submitted document's `name`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Submission time, RFC 3339 UTC.
    pub created_at: String,
    /// When a worker started it, RFC 3339 UTC.
    pub started_at: Option<String>,
    /// When it reached a terminal status, RFC 3339 UTC.
    pub finished_at: Option<String>,
    /// Latest progress snapshot (null before the first one): a fit's or a study's `Snapshot`, an
    /// uncertainty run's `UncertaintySnapshot`.
    #[schema(value_type = Option<JobProgress>)]
    pub progress: Option<Box<RawValue>>,
    /// Why the job failed or was interrupted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// The worker id of the process that runs or ran it (null while it is queued); each process
    /// logs its id at startup and shows it at `/healthz`.
    pub worker: Option<String>,
    /// How many times a worker has started it: 1 normally, more when a worker's process died and
    /// its lease expired, and another worker ran the job again (0 while it is queued the first time).
    pub attempts: u32,
}

fn raw(json: Option<String>) -> Option<Box<RawValue>> {
    json.and_then(|j| RawValue::from_string(j).ok())
}

impl JobState {
    /// The state of a stored row, with the live state (fresher progress and status) of a job this
    /// process is running laid over it; also returns the row's result JSON.
    pub fn new(record: JobRecord, live: Option<&LiveState>) -> (Self, Option<Box<RawValue>>) {
        let (status, progress) = match live {
            // Once the row is terminal it is the whole truth (the live state may lag behind it).
            Some(l) if !l.status.is_terminal() && !record.status.is_terminal() => (
                l.status,
                l.progress.as_ref().and_then(|s| serde_json::value::to_raw_value(s).ok()).or(raw(record.progress_json)),
            ),
            _ => (record.status, raw(record.progress_json)),
        };
        let state = Self {
            id: record.id,
            status,
            name: record.name,
            created_at: record.created_at,
            started_at: record.started_at,
            finished_at: record.finished_at,
            progress,
            detail: record.detail,
            worker: if status == JobStatus::Queued { None } else { record.worker },
            attempts: record.attempts,
        };
        (state, raw(record.result_json))
    }
}

/// A fit: its status, latest progress and, once it has one, its report.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FitResource {
    /// Status, progress and timestamps.
    #[serde(flatten)]
    pub job: JobState,
    /// The `crashfit.fit/1` report: present for `done` and `cancelled` fits, and for fits
    /// interrupted by a graceful shutdown (best result so far, `stopped: cancelled`).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<crate::fit::FitReport>)]
    pub report: Option<Box<RawValue>>,
    /// Related resources.
    pub links: FitLinks,
}

impl FitResource {
    /// The resource of a stored fit and, when this process runs it, its live state.
    pub fn new(record: JobRecord, live: Option<&LiveState>) -> Self {
        let links = FitLinks::of(&record.id);
        let (job, report) = JobState::new(record, live);
        Self { job, report, links }
    }
}

/// Where to find a fit's related resources.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FitLinks {
    /// This resource.
    #[serde(rename = "self")]
    pub this: String,
    /// Its server-sent event stream.
    pub events: String,
    /// The case exactly as submitted.
    pub case: String,
}

impl FitLinks {
    /// The links of fit `id`.
    pub fn of(id: &str) -> Self {
        Self {
            this: format!("/v1/fits/{id}"),
            events: format!("/v1/fits/{id}/events"),
            case: format!("/v1/fits/{id}/case"),
        }
    }
}

/// A study: its status, latest progress and, once it has one, its result.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StudyResource {
    /// Status, progress (`evaluations` counts finished runs) and timestamps.
    #[serde(flatten)]
    pub job: JobState,
    /// The `crashfit.study_result/1` document, the same as `crashfit study` prints: present for
    /// `done` and `cancelled` studies, and for studies interrupted by a graceful shutdown (the runs
    /// finished before it; `stopped` says why it ended).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub result: Option<Box<RawValue>>,
    /// Related resources.
    pub links: StudyLinks,
}

impl StudyResource {
    /// The resource of a stored study and, when this process runs it, its live state.
    pub fn new(record: JobRecord, live: Option<&LiveState>) -> Self {
        let links = StudyLinks::of(&record.id);
        let (job, result) = JobState::new(record, live);
        Self { job, result, links }
    }
}

/// Where to find a study's related resources.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StudyLinks {
    /// This resource.
    #[serde(rename = "self")]
    pub this: String,
    /// Its server-sent event stream.
    pub events: String,
    /// The study document exactly as submitted.
    pub study: String,
    /// The result table as CSV (once there is a result).
    pub csv: String,
    /// The result plot as SVG (once there is a result).
    pub plot: String,
}

impl StudyLinks {
    /// The links of study `id`.
    pub fn of(id: &str) -> Self {
        Self {
            this: format!("/v1/studies/{id}"),
            events: format!("/v1/studies/{id}/events"),
            study: format!("/v1/studies/{id}/study"),
            csv: format!("/v1/studies/{id}.csv"),
            plot: format!("/v1/studies/{id}/plot.svg"),
        }
    }
}

/// An uncertainty run: its status, latest progress and, once it has one, its report.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct UncertaintyResource {
    /// Status, progress (the sampler's phase, evaluations, steps, acceptance and latest
    /// convergence check) and timestamps.
    #[serde(flatten)]
    pub job: JobState,
    /// The `crashfit.uncertainty/1` report, the same as `crashfit uncertainty` prints: present
    /// for `done` and `cancelled` runs, and for runs interrupted by a graceful shutdown (the draws
    /// made before it; `stopped` says why it ended and `diagnostics.met` whether to rely on it).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<crate::uncertainty::UncertaintyReport>)]
    pub result: Option<Box<RawValue>>,
    /// Related resources.
    pub links: UncertaintyLinks,
}

/// Where to find an uncertainty run's related resources.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct UncertaintyLinks {
    /// This resource.
    #[serde(rename = "self")]
    pub this: String,
    /// Its server-sent event stream.
    pub events: String,
    /// The case exactly as submitted.
    pub case: String,
    /// The thinned sample table as CSV (once there is a result).
    pub csv: String,
    /// The histograms and the speed–speed scatter as SVG (once there is a result).
    pub plot: String,
}

impl UncertaintyLinks {
    /// The links of uncertainty run `id`.
    pub fn of(id: &str) -> Self {
        Self {
            this: format!("/v1/uncertainties/{id}"),
            events: format!("/v1/uncertainties/{id}/events"),
            case: format!("/v1/uncertainties/{id}/case"),
            csv: format!("/v1/uncertainties/{id}.csv"),
            plot: format!("/v1/uncertainties/{id}/plot.svg"),
        }
    }
}

/// A job resource: which kind of job it shows, and how a stored row becomes it.
pub trait JobResource: Serialize + Send + Sized {
    /// The kind of job.
    const KIND: JobKind;

    /// The resource of a stored job and, when this process runs it, its live state.
    fn of(record: JobRecord, live: Option<&LiveState>) -> Self;

    /// Its URL (`Location` of a `202`).
    fn location(&self) -> &str;
}

impl JobResource for FitResource {
    const KIND: JobKind = JobKind::Fit;

    fn of(record: JobRecord, live: Option<&LiveState>) -> Self {
        Self::new(record, live)
    }

    fn location(&self) -> &str {
        &self.links.this
    }
}

impl JobResource for StudyResource {
    const KIND: JobKind = JobKind::Study;

    fn of(record: JobRecord, live: Option<&LiveState>) -> Self {
        Self::new(record, live)
    }

    fn location(&self) -> &str {
        &self.links.this
    }
}

impl JobResource for UncertaintyResource {
    const KIND: JobKind = JobKind::Uncertainty;

    fn of(record: JobRecord, live: Option<&LiveState>) -> Self {
        let links = UncertaintyLinks::of(&record.id);
        let (job, result) = JobState::new(record, live);
        Self { job, result, links }
    }

    fn location(&self) -> &str {
        &self.links.this
    }
}

/// The fields of one job in a list.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct JobSummary {
    /// Job id.
    pub id: String,
    /// Lifecycle status (as stored; a running job's progress is on its own resource).
    pub status: JobStatus,
    /// The submitted document's `name`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Best evidence error of the result, percent, once there is one (fits, and studies whose case
    /// has evidence).
    pub error_percent: Option<f64>,
    /// Submission time, RFC 3339 UTC.
    pub created_at: String,
    /// When it reached a terminal status, RFC 3339 UTC.
    pub finished_at: Option<String>,
}

impl From<JobSummaryRecord> for JobSummary {
    fn from(r: JobSummaryRecord) -> Self {
        Self {
            id: r.id,
            status: r.status,
            name: r.name,
            error_percent: r.error_percent,
            created_at: r.created_at,
            finished_at: r.finished_at,
        }
    }
}

/// One fit in a list.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FitSummary {
    /// The fit's id, status and times.
    #[serde(flatten)]
    pub job: JobSummary,
    /// Related resources.
    pub links: FitLinks,
}

impl From<JobSummaryRecord> for FitSummary {
    fn from(r: JobSummaryRecord) -> Self {
        Self { links: FitLinks::of(&r.id), job: r.into() }
    }
}

/// One study in a list.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StudySummary {
    /// The study's id, status and times.
    #[serde(flatten)]
    pub job: JobSummary,
    /// Related resources.
    pub links: StudyLinks,
}

impl From<JobSummaryRecord> for StudySummary {
    fn from(r: JobSummaryRecord) -> Self {
        Self { links: StudyLinks::of(&r.id), job: r.into() }
    }
}

/// One uncertainty run in a list.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct UncertaintySummary {
    /// The run's id, status and times (`error_percent` is its best point's).
    #[serde(flatten)]
    pub job: JobSummary,
    /// Related resources.
    pub links: UncertaintyLinks,
}

impl From<JobSummaryRecord> for UncertaintySummary {
    fn from(r: JobSummaryRecord) -> Self {
        Self { links: UncertaintyLinks::of(&r.id), job: r.into() }
    }
}

/// A page of uncertainty runs, newest first.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct UncertaintyList {
    /// The runs on this page.
    pub items: Vec<UncertaintySummary>,
    /// Pass as `cursor` to get the next (older) page; null on the last page.
    pub next_cursor: Option<String>,
}

/// A page of fits, newest first.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FitList {
    /// The fits on this page.
    pub items: Vec<FitSummary>,
    /// Pass as `cursor` to get the next (older) page; null on the last page.
    pub next_cursor: Option<String>,
}

/// A page of studies, newest first.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StudyList {
    /// The studies on this page.
    pub items: Vec<StudySummary>,
    /// Pass as `cursor` to get the next (older) page; null on the last page.
    pub next_cursor: Option<String>,
}

/// Query of `GET /v1/fits`, `GET /v1/studies` and `GET /v1/uncertainties`.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ListParams {
    /// Page size. Default 20; valid [1, 100].
    pub limit: Option<usize>,
    /// Opaque cursor from a previous page's `next_cursor`.
    pub cursor: Option<String>,
}

/// Query of `POST /v1/fits`, `POST /v1/studies` and `POST /v1/uncertainties`.
#[derive(Clone, Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct CreateParams {
    /// Answer with the finished job (200) if it ends within the server's wait limit (default
    /// 30 s); otherwise the usual 202. Default false.
    #[serde(default)]
    pub wait: bool,
}

/// The payload of every job event (`snapshot`, `progress`, `done`) of a fit, a study or an
/// uncertainty run.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct JobEvent {
    /// Job id.
    pub id: String,
    /// Lifecycle status.
    pub status: JobStatus,
    /// Latest progress snapshot (as the job resource's `progress`).
    #[schema(value_type = Option<JobProgress>)]
    pub progress: Option<Box<RawValue>>,
    /// Why the job failed or was interrupted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

impl JobEvent {
    /// The event for a live state.
    pub fn live(id: &str, s: &LiveState) -> Self {
        Self {
            id: id.into(),
            status: s.status,
            progress: s.progress.as_ref().and_then(|p| serde_json::value::to_raw_value(p).ok()),
            detail: s.detail.clone(),
        }
    }

    /// The event for a job's resource state.
    pub fn of(job: &JobState) -> Self {
        Self { id: job.id.clone(), status: job.status, progress: job.progress.clone(), detail: job.detail.clone() }
    }

    /// True when `other` says the same (status, progress and detail).
    pub fn same_as(&self, other: &JobEvent) -> bool {
        self.status == other.status
            && self.detail == other.detail
            && self.progress.as_ref().map(|p| p.get()) == other.progress.as_ref().map(|p| p.get())
    }
}

/// `GET /healthz`.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok`; `shutting_down` or `store_unavailable` (with status 503).
    pub status: String,
    /// crashfit version.
    pub version: String,
    /// The job store's readiness check (a write read back): `ok`, or `failing` (the log has the cause).
    pub store: String,
    /// This process's worker id, as in the `worker` of the jobs it runs.
    pub worker: String,
}
